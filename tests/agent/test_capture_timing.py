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


def test_a_jump_further_than_allowed_is_believed_once_the_stream_goes_on_from_it():
    """A reader starved for longer than the allowance: the next packets follow on from the
    first one refused, so the jump is real; refusing them would refuse the rest of the run."""
    clock = DeviceClock(RATE_HZ)
    feed(clock, steady(0, 1000))  # to 5 s
    t_s, kept = clock.seconds(np.array([3000, 3001, 3002]), 5.01)
    assert list(kept) == [False, True, True] and clock.dropped == {"replayed": 1}
    np.testing.assert_allclose(t_s, [3001 / RATE_HZ, 3002 / RATE_HZ])


def _stream_and_lines(device: DeviceClock, program: ProgramClock, until_wall_s: float,
                      burst_delay_s, line_delay_s, offset_s: float = 2.0,
                      from_wall_s: float = 0.0) -> None:
    """The WIMU's bursts of 10 samples (WIMU time = wall time at its taking) and a status line
    every 0.1 s of program time (= WIMU time - offset_s), each arriving after its given delay
    (functions of the time it was taken), fed to the clocks in order of arrival."""
    events = [(t + 0.05 + burst_delay_s(t), "burst", t)
              for t in np.arange(from_wall_s, until_wall_s, 0.05)]
    events += [(t + line_delay_s(t), "line", t)
               for t in np.arange(from_wall_s + 0.05, until_wall_s, 0.1)]
    for arrival_s, kind, taken_s in sorted(events):
        if kind == "burst":
            first = round(taken_s * RATE_HZ)
            device.seconds(np.arange(first, first + 10) % MODULO, arrival_s)
        else:
            program.date(taken_s - offset_s, arrival_s)


def test_program_clock_takes_the_prompt_lines_offset():
    device = DeviceClock(RATE_HZ)
    program = ProgramClock(device)
    _stream_and_lines(device, program, 5.0, lambda t: 0.0,
                      lambda t: 0.3 if round(t * 10) % 7 == 0 else 0.0)
    # The late lines lie above; the bursts' newest sample is one period old when it comes.
    assert abs(program.device_s(1.0) - 3.0) < 2 / RATE_HZ


def test_a_backlog_of_late_bursts_does_not_drag_the_program_clock():
    """A starved reader: for 3 s every burst is read half a second late, the status lines on
    time. Dated by the late bursts alone, "now" would lag and the lines' offsets fall by the
    backlog's age (stop angles came out 100+ degrees off that way at x10)."""
    device = DeviceClock(RATE_HZ)
    program = ProgramClock(device)
    _stream_and_lines(device, program, 8.0, lambda t: 0.5 if 4.0 <= t < 7.0 else 0.0,
                      lambda t: 0.0)
    assert abs(program.device_s(1.0) - 3.0) < 2 / RATE_HZ


def test_lines_are_dated_again_once_the_clock_knows_more():
    """Lines that came before the WIMU's rate was known are dated by what is known later."""
    device = DeviceClock(RATE_HZ)
    program = ProgramClock(device)
    _stream_and_lines(device, program, 0.15, lambda t: 0.0, lambda t: 0.0)
    assert not program.ready  # too little of the WIMU's stream to tell its rate
    _stream_and_lines(device, program, 3.0, lambda t: 0.0, lambda t: 0.0, from_wall_s=0.15)
    assert program.ready and abs(program.device_s(0.0) - 2.0) < 2 / RATE_HZ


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
