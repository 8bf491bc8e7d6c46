"""The WIMU clock: only packets that move the counter forward, plausibly, move it."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.capture_timing import DeviceClock, ProgramClock

RATE_HZ = 200.0
MODULO = 65536


def feed(clock: DeviceClock, bursts: list[tuple[float, list[int]]]) -> list[float]:
    times: list[float] = []
    for wall_s, sequences in bursts:
        t_s, kept = clock.seconds(np.array(sequences), wall_s)
        assert kept.sum() == len(t_s)
        times += list(t_s)
    return times


def steady(first: int, count: int, per_burst: int = 10) -> list[tuple[float, list[int]]]:
    """A clean stream at RATE_HZ in bursts, arriving as they are taken (wall = WIMU time)."""
    return [((i + per_burst) / RATE_HZ, [(first + j) % MODULO for j in range(i, i + per_burst)])
            for i in range(0, count, per_burst)]


def test_clean_stream_unwraps_through_the_counter_wrap():
    clock = DeviceClock(RATE_HZ)
    times = feed(clock, steady(MODULO - 100, 400))
    np.testing.assert_allclose(times, np.arange(400) / RATE_HZ)
    assert clock.dropped == {} and clock.first_sequence == MODULO - 100


def test_one_reordered_packet_never_moves_the_clock():
    clock = DeviceClock(RATE_HZ)
    feed(clock, steady(0, 100))
    t_s, kept = clock.seconds(np.array([101, 100, 102]), 0.52)  # 100 came after 101
    np.testing.assert_allclose(t_s, [101 / RATE_HZ, 102 / RATE_HZ])
    assert list(kept) == [True, False, True]
    assert clock.dropped == {"reordered": 1}
    assert clock.latest_s == 102 / RATE_HZ  # not +327.7 s


def test_duplicates_and_replays_are_dropped_by_reason():
    clock = DeviceClock(RATE_HZ)
    feed(clock, steady(5000, 1000))   # up to sequence 5999, 5 s of stream
    t_s, kept = clock.seconds(np.array([5999, 5999, 3000, 6000]), 5.01)
    assert list(kept) == [False, False, False, True]
    assert clock.dropped == {"duplicate": 2, "replayed": 1}
    assert t_s[0] == 1000 / RATE_HZ


def test_an_old_packet_ahead_after_the_wrap_is_a_replay():
    """A packet from long ago that lies ahead of the counter (mod 65536) is further ahead
    than the WIMU can have counted since the last packet."""
    clock = DeviceClock(RATE_HZ)
    feed(clock, steady(0, 1000))
    t_s, kept = clock.seconds(np.array([20000, 1000]), 5.01)
    assert list(kept) == [False, True] and clock.dropped == {"replayed": 1}
    # A real gap (the base station was silent for 3 s) is believed.
    t_s, kept = clock.seconds(np.array([1600]), 8.0)
    assert kept.all() and t_s[0] == 1600 / RATE_HZ


def test_program_clock_takes_the_prompt_lines_offset():
    clock = ProgramClock()
    for k in range(50):
        late_s = 0.3 if k % 7 == 0 else 0.0
        clock.date(k * 0.1, 2.0 + k * 0.1 + late_s)
    assert abs(clock.device_s(1.0) - 3.0) < 1e-9  # the late lines lie above


@st.composite
def faulty_streams(draw):
    """A true stream of n samples, then drops, duplicates, local reorders and replays."""
    n = draw(st.integers(min_value=20, max_value=2500))
    first = draw(st.integers(min_value=0, max_value=MODULO - 1))
    drop_p = draw(st.floats(min_value=0.0, max_value=0.3))
    dup_p = draw(st.floats(min_value=0.0, max_value=0.2))
    swap_p = draw(st.floats(min_value=0.0, max_value=0.2))
    replay_p = draw(st.floats(min_value=0.0, max_value=0.05))
    seed = draw(st.integers(min_value=0, max_value=2**32 - 1))
    rng = np.random.default_rng(seed)
    # The first packet is delivered intact: it defines the run's zero.
    packets = [0] + [i for i in range(1, n) if rng.random() >= drop_p]
    delivered: list[int] = []
    for index in packets:
        delivered.append(index)
        if rng.random() < dup_p:
            delivered.append(index)
        if delivered and rng.random() < replay_p:
            delivered.append(int(rng.integers(0, index + 1)))
    for k in range(1, len(delivered) - 1):
        if rng.random() < swap_p:
            delivered[k], delivered[k + 1] = delivered[k + 1], delivered[k]
    return first, delivered


@settings(max_examples=60, deadline=None)
@given(faulty_streams())
def test_every_kept_sample_is_within_one_period_of_its_true_time(stream):
    first, delivered = stream
    clock = DeviceClock(RATE_HZ)
    true_s: list[float] = []
    kept_s: list[float] = []
    for start in range(0, len(delivered), 8):
        burst = delivered[start:start + 8]
        wall_s = max(burst) / RATE_HZ + 0.01  # a burst arrives after its samples were taken
        t_s, kept = clock.seconds(np.array([(first + i) % MODULO for i in burst]), wall_s)
        kept_s += list(t_s)
        true_s += [i / RATE_HZ for i, keep in zip(burst, kept, strict=True) if keep]
    assert np.all(np.abs(np.array(kept_s) - np.array(true_s)) <= 1 / RATE_HZ)
    assert np.all(np.diff(kept_s) > 0)  # kept samples move the clock forward only
