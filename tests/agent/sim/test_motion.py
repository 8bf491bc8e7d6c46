"""TableMotion: ramp durations, settling, ripple, the position integral, thread-safe sampling."""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from agent.sim.clock import SimClock
from agent.sim.motion import TableMotion

TIME_SCALE = 10.0


@pytest.fixture
def clock() -> SimClock:
    return SimClock(time_scale=TIME_SCALE)


@pytest.fixture
def motion(clock: SimClock) -> TableMotion:
    return TableMotion(
        clock, accel_dps2=500.0, decel_dps2=250.0, settle_tau_s=0.1,
        settle_amplitude_dps=2.0, ripple_dps=0.05, ripple_hz=10.0,
    )


def timed(clock: SimClock, command) -> tuple[float, float]:
    """Run a motion command; return the simulated times just before and after it."""
    before_s = clock.now_s()
    command()
    return before_s, clock.now_s()


def wait_until(clock: SimClock, t_s: float) -> None:
    clock.sleep(t_s - clock.now_s())


def test_ramp_duration_is_delta_rate_over_accl(clock, motion):
    before_s, after_s = timed(clock, lambda: motion.command_rate(1000.0))
    assert before_s + 2.0 <= motion.arrival_s() <= after_s + 2.0  # 1000 deg/s / 500 deg/s^2
    assert motion.is_accelerating(after_s + 1.9) and not motion.is_accelerating(after_s + 2.01)
    middle = motion.state_at(after_s + 1.0)
    assert middle.rate_dps == pytest.approx(500.0, abs=500.0 * (after_s - before_s) + 1e-6)
    assert middle.accel_dps2 == pytest.approx(500.0)


def test_slowing_uses_decl_and_through_zero_both(clock, motion):
    motion.command_rate(500.0)  # 1 s at ACCL
    wait_until(clock, motion.arrival_s() + 1.0)  # settled: the transient is ~e^-10
    before_s, after_s = timed(clock, lambda: motion.command_rate(-500.0))
    # 2 s down to 0 at DECL, then 1 s up at ACCL.
    assert before_s + 3.0 - 1e-3 <= motion.arrival_s() <= after_s + 3.0 + 1e-3
    assert motion.state_at(after_s + 1.0).accel_dps2 == pytest.approx(-250.0)
    assert motion.state_at(after_s + 2.5).accel_dps2 == pytest.approx(-500.0)


def test_no_ramp_slew_changes_rate_at_once(clock, motion):
    before_s, after_s = timed(clock, lambda: motion.command_rate(300.0, ramp=False))
    assert before_s <= motion.arrival_s() <= after_s
    assert motion.state_at(after_s + 2.0).rate_dps == pytest.approx(300.0, abs=0.1)


def test_settling_transient_decays_and_ripple_stays(clock, motion):
    motion.command_rate(100.0)
    arrival_s = motion.arrival_s()
    _, rate, _ = motion.states(arrival_s + np.linspace(0.0, 0.3, 300))
    assert np.max(np.abs(rate - 100.0)) > 0.5  # it rings after the ramp
    assert not motion.settled(arrival_s + 0.05)
    assert motion.settled(arrival_s + motion.settle_time_s + 1e-6)
    _, rate_late, _ = motion.states(arrival_s + 2.0 + np.linspace(0.0, 1.0, 1000))
    assert np.max(np.abs(rate_late - 100.0)) == pytest.approx(0.05, rel=0.05)  # ripple only
    assert np.mean(rate_late) == pytest.approx(100.0, abs=1e-3)


def test_rate_is_continuous_across_commands(clock, motion):
    motion.command_rate(200.0)
    wait_until(clock, clock.now_s() + 0.2)  # mid-ramp
    before_s, after_s = timed(clock, lambda: motion.command_rate(-100.0))
    dt_s = 1e-6
    t = np.arange(before_s - 1e-3, after_s + 1e-3, dt_s)
    _, rate, _ = motion.states(t)
    # Neighbouring samples differ by no more than the largest acceleration allows.
    assert np.max(np.abs(np.diff(rate))) < 600.0 * dt_s


def test_angle_is_the_integral_of_rate(clock, motion):
    motion.command_rate(360.0)
    wait_until(clock, clock.now_s() + 1.0)
    motion.command_rate(-90.0)
    wait_until(clock, clock.now_s() + 0.5)
    motion.stop()
    end_s = motion.arrival_s() + 1.0
    t = np.linspace(0.0, end_s, 400_001)
    angle, rate, accel = motion.states(t)
    integral_deg = np.concatenate(([0.0], np.cumsum((rate[1:] + rate[:-1]) / 2.0 * np.diff(t))))
    assert np.max(np.abs(angle - integral_deg)) < 1e-3
    derivative = np.diff(rate) / np.diff(t)
    assert np.median(np.abs(derivative - (accel[1:] + accel[:-1]) / 2.0)) < 0.1


def test_position_move_is_a_trapezoid_ending_on_target(clock, motion):
    before_s, after_s = timed(clock, lambda: motion.command_position(180.0, rate_dps=90.0))
    # 0.18 s up (90/500), 0.36 s down (90/250), cruise covers the rest at 90 deg/s.
    ramps_deg = 90.0 * (0.18 + 0.36) / 2.0
    duration_s = 0.18 + (180.0 - ramps_deg) / 90.0 + 0.36
    assert before_s + duration_s <= motion.arrival_s() <= after_s + duration_s
    assert motion.state_at(after_s + 1.0).rate_dps == pytest.approx(90.0)
    final = motion.state_at(motion.arrival_s() + 1.0)
    assert final.angle_deg == pytest.approx(180.0, abs=1e-9)
    assert final.rate_dps == 0.0
    assert not motion.moving(motion.arrival_s() + 1.0)


def test_short_position_move_is_a_triangle(clock, motion):
    motion.command_position(-1.0, rate_dps=1000.0)
    peak_dps = math.sqrt(2.0 * 1.0 * 500.0 * 250.0 / 750.0)
    _, rate, _ = motion.states(np.linspace(clock.now_s(), motion.arrival_s(), 100_001))
    assert np.max(np.abs(rate)) == pytest.approx(peak_dps, rel=1e-3)
    assert motion.state_at(motion.arrival_s() + 1.0).angle_deg == pytest.approx(-1.0)


def test_estop_brakes_at_the_estop_rate(clock, motion):
    motion.command_rate(2000.0, ramp=False)
    before_s, after_s = timed(clock, motion.estop)
    braking_s = 2000.0 / motion.estop_decel_dps2
    assert before_s + braking_s - 1e-3 <= motion.arrival_s() <= after_s + braking_s + 1e-3
    assert abs(motion.state_at(motion.arrival_s() + 1.0).rate_dps) < 0.5


def test_history_is_bounded_and_recent_past_still_exact():
    clock = SimClock(time_scale=1000.0)
    motion = TableMotion(clock, history_s=1.0)
    for k in range(100):
        motion.command_rate(100.0 if k % 2 else -100.0)
        clock.sleep(0.1)
    assert len(motion._snapshot) < 40
    angle, rate, _ = motion.states(clock.now_s() - np.linspace(0.0, 0.9, 10))
    assert np.all(np.isfinite(angle)) and np.all(np.abs(rate) <= 102.5)


def test_bad_parameters_are_refused(clock):
    with pytest.raises(ValueError, match="accel_dps2 must be a finite number > 0"):
        TableMotion(clock, accel_dps2=0.0)
    with pytest.raises(ValueError, match="rate_dps must be finite"):
        TableMotion(clock).command_rate(math.nan)


def test_sampling_from_another_thread_while_commanding():
    clock = SimClock(time_scale=50.0)
    motion = TableMotion(clock)
    errors: list[BaseException] = []
    done = threading.Event()

    def sample() -> None:
        try:
            while not done.is_set():
                t = clock.now_s() - np.linspace(0.0, 10.0, 2000)
                angle, rate, accel = motion.states(t)
                assert np.all(np.isfinite(angle)) and np.all(np.isfinite(rate))
        except BaseException as exc:  # noqa: BLE001 - reported to the main thread
            errors.append(exc)

    sampler = threading.Thread(target=sample)
    sampler.start()
    for k in range(300):
        motion.command_rate((k % 7) * 100.0)
    done.set()
    sampler.join(timeout=10)
    assert not errors


def test_a_late_command_starts_where_the_wimus_samples_end():
    clock = SimClock(time_scale=1.0)
    motion = TableMotion(clock)
    sampled_s = clock.now_s() + 0.5
    _, rate, _ = motion.sample(np.linspace(clock.now_s(), sampled_s, 50))
    motion.command_rate(100.0, ramp=False, at_s=clock.now_s())  # given before those samples
    assert motion.state_at(sampled_s).rate_dps == 0.0 and np.all(rate == 0.0)
    assert motion.state_at(sampled_s + 0.01).rate_dps > 99.0


def test_what_the_wimu_sampled_is_never_rewritten_by_commands_from_another_thread():
    """The base station samples in chunks up to now while a late program commands moves a
    little in the past: the samples must stay what the final plan says, so they integrate
    to the table's angle (they once missed slivers of motion, degrees off in an azimuth run)."""
    clock = SimClock(time_scale=20.0)
    motion = TableMotion(clock)
    times, angles = [], []
    done = threading.Event()

    def sample() -> None:
        next_s = 0.0
        while not done.is_set():
            t = np.arange(next_s, clock.now_s(), 0.001)
            if t.size:
                angle, _, _ = motion.sample(t)
                times.append(t)
                angles.append(angle)
                next_s = float(t[-1]) + 0.001

    sampler = threading.Thread(target=sample)
    sampler.start()
    try:
        for k in range(400):
            motion.command_position(90.0 * (k % 2), 900.0, at_s=clock.now_s() - 0.05)
    finally:
        done.set()
        sampler.join(timeout=10)
    t = np.concatenate(times)
    assert t[-1] - t[0] < motion.history_s  # the plan still covers every sample
    np.testing.assert_array_equal(np.concatenate(angles), motion.states(t)[0])
