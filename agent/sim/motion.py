"""The turntable's motion on simulated time: ramps, settling transient, ripple, position.

The motion is a list of segments, each closed-form from its start time t0 (u = t - t0):

    rate(u)  = rate0 + accel*u + transient*T(u) + ripple*R(u)
    angle(u) = angle0 + rate0*u + accel*u^2/2 + transient*∫T + ripple*∫R

A ramp is a segment with accel = ±ACCL/DECL and no transient or ripple. The hold that follows
it carries the settling transient T(u) = exp(-u/tau) sin(2 pi f_settle u) (the stepper
overshooting and ringing after it reaches the rate) and, at a non-zero rate, the stepper's
rate ripple R(u) = sin(2 pi f_ripple u). Both start at zero, so rate is continuous; a new
command starts its ramp from the actual rate, so rate stays continuous across commands too.

Commands plan their segments ahead from "now"; `states()` evaluates any time, past or planned,
from an immutable snapshot, so the WIMU simulator may sample from another thread while the
controller commands. What the WIMU has sampled (`sample()`) is the past: a command for an
earlier time starts when the samples end, so the samples always integrate to where the table
is. (The WIMU's thread runs the controller's program up to each chunk first, see
agent.sim.turntable, so a program's own moves are never that late.) History older than
`history_s` is dropped.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from agent.sim.clock import SimClock


@dataclass(frozen=True)
class MotionState:
    angle_deg: float
    rate_dps: float
    accel_dps2: float


# One segment: (t0_s, angle0_deg, rate0_dps, accel_dps2, transient_dps, ripple_dps).
_Segment = tuple[float, float, float, float, float, float]


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _non_negative(name: str, value: float) -> float:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


class TableMotion:
    def __init__(
        self,
        clock: SimClock,
        accel_dps2: float = 1000.0,
        decel_dps2: float = 1000.0,
        settle_tau_s: float = 0.08,
        settle_amplitude_dps: float = 2.0,
        ripple_dps: float = 0.05,
        ripple_hz: float = 12.0,
        *,
        settle_hz: float = 4.0,
        estop_decel_dps2: float = 10000.0,
        settle_tolerance_dps: float = 0.01,
        history_s: float = 60.0,
    ) -> None:
        self.clock = clock
        self.accel_dps2 = _positive("accel_dps2", accel_dps2)
        self.decel_dps2 = _positive("decel_dps2", decel_dps2)
        self.settle_tau_s = _positive("settle_tau_s", settle_tau_s)
        self.settle_amplitude_dps = _non_negative("settle_amplitude_dps", settle_amplitude_dps)
        self.ripple_dps = _non_negative("ripple_dps", ripple_dps)
        self.ripple_hz = _positive("ripple_hz", ripple_hz)
        self.settle_hz = _positive("settle_hz", settle_hz)
        self.estop_decel_dps2 = _positive("estop_decel_dps2", estop_decel_dps2)
        self.settle_tolerance_dps = _positive("settle_tolerance_dps", settle_tolerance_dps)
        self.history_s = _positive("history_s", history_s)
        self._lock = threading.Lock()
        self._segments: list[_Segment] = [(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
        self._snapshot = np.array(self._segments, dtype=float)
        self.sampled_until_s = 0.0  # the latest time the WIMU has sampled the motion at

    # -- commands -------------------------------------------------------------------------

    def command_rate(self, rate_dps: float, ramp: bool = True, at_s: float | None = None) -> None:
        """SLEW: go to a constant rate, ramping at ACCL/DECL (or at once when ramp is False).

        `at_s`: the simulated time the command is given (a program's own time), else now.
        """
        rate_dps = float(rate_dps)
        if not math.isfinite(rate_dps):
            raise ValueError(f"rate_dps must be finite, got {rate_dps!r}")
        with self._lock:
            t_s, angle_deg, v0_dps = self._start_plan(at_s)
            if ramp:
                t_s, angle_deg = self._plan_ramp(
                    t_s, angle_deg, v0_dps, rate_dps, self.accel_dps2, self.decel_dps2
                )
            self._plan_hold(t_s, angle_deg, rate_dps, rate_dps - v0_dps)

    def command_position(self, angle_deg: float, rate_dps: float,
                         at_s: float | None = None) -> None:
        """MOVA: stop if moving, then a trapezoid (ACCL, |rate_dps|, DECL) to angle_deg.

        The move ends exactly on angle_deg with no ringing: the stepper is in position mode.
        """
        angle_deg = float(angle_deg)
        if not math.isfinite(angle_deg):
            raise ValueError(f"angle_deg must be finite, got {angle_deg!r}")
        cruise_dps = _positive("rate_dps (absolute)", abs(float(rate_dps)))
        with self._lock:
            t_s, a_deg, v0_dps = self._start_plan(at_s)
            t_s, a_deg = self._plan_ramp(t_s, a_deg, v0_dps, 0.0, self.accel_dps2, self.decel_dps2)
            distance_deg = angle_deg - a_deg
            sign = math.copysign(1.0, distance_deg)
            acc, dec = self.accel_dps2, self.decel_dps2
            d = abs(distance_deg)
            # Triangle when the distance is too short to reach the cruise rate.
            peak_dps = min(cruise_dps, math.sqrt(2.0 * d * acc * dec / (acc + dec)))
            t_up_s, t_down_s = peak_dps / acc, peak_dps / dec
            ramps_deg = peak_dps * (t_up_s + t_down_s) / 2.0
            t_cruise_s = (d - ramps_deg) / peak_dps if peak_dps > 0 else 0.0
            if peak_dps > 0:
                self._segments.append((t_s, a_deg, 0.0, sign * acc, 0.0, 0.0))
                t_s += t_up_s
                a_deg += sign * peak_dps * t_up_s / 2.0
                self._segments.append((t_s, a_deg, sign * peak_dps, 0.0, 0.0, 0.0))
                t_s += max(t_cruise_s, 0.0)
                a_deg += sign * peak_dps * max(t_cruise_s, 0.0)
                self._segments.append((t_s, a_deg, sign * peak_dps, -sign * dec, 0.0, 0.0))
                t_s += t_down_s
            self._segments.append((t_s, angle_deg, 0.0, 0.0, 0.0, 0.0))
            self._publish()

    def stop(self, at_s: float | None = None) -> None:
        """SSTP: decelerate to rest at DECL."""
        self.command_rate(0.0, at_s=at_s)

    def estop(self) -> None:
        """Emergency stop: brake to rest at the e-stop deceleration."""
        with self._lock:
            t_s, angle_deg, v0_dps = self._start_plan()
            t_s, angle_deg = self._plan_ramp(
                t_s, angle_deg, v0_dps, 0.0, self.estop_decel_dps2, self.estop_decel_dps2
            )
            self._plan_hold(t_s, angle_deg, 0.0, -v0_dps)

    # -- queries --------------------------------------------------------------------------

    def sample(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`states(t_s)` for the WIMU, whose samples are the past no command may rewrite."""
        t = np.asarray(t_s, dtype=float)
        with self._lock:
            # One step under the commands' lock: a plan published between reading the
            # snapshot and marking the times would start inside samples taken without it,
            # and they would integrate short of the table's angle by that sliver of motion.
            seg = self._snapshot
            if t.size:
                self.sampled_until_s = max(self.sampled_until_s, float(t.max()))
        return self._evaluate(seg, t)

    def states(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(angle_deg, rate_dps, accel_dps2) at simulated times t_s (any shape)."""
        return self._evaluate(self._snapshot, np.asarray(t_s, dtype=float))

    def _evaluate(self, seg: np.ndarray,
                  t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        idx = np.clip(np.searchsorted(seg[:, 0], t, side="right") - 1, 0, len(seg) - 1)
        t0, angle0, rate0, accel, transient, ripple = (seg[idx, k] for k in range(6))
        u = np.maximum(t - t0, 0.0)
        w_s = 2.0 * math.pi * self.settle_hz
        inv_tau = 1.0 / self.settle_tau_s
        decay = np.exp(-u * inv_tau)
        sin_s, cos_s = np.sin(w_s * u), np.cos(w_s * u)
        w_r = 2.0 * math.pi * self.ripple_hz
        sin_r, cos_r = np.sin(w_r * u), np.cos(w_r * u)
        rate = rate0 + accel * u + transient * decay * sin_s + ripple * sin_r
        transient_integral = (w_s - decay * (w_s * cos_s + inv_tau * sin_s)) / (
            w_s * w_s + inv_tau * inv_tau
        )
        angle = (
            angle0
            + rate0 * u
            + 0.5 * accel * u * u
            + transient * transient_integral
            + ripple * (1.0 - cos_r) / w_r
        )
        acceleration = (
            accel + transient * decay * (w_s * cos_s - inv_tau * sin_s) + ripple * w_r * cos_r
        )
        return angle, rate, acceleration

    def state_at(self, t_s: float) -> MotionState:
        angle, rate, accel = self.states(np.array([t_s]))
        return MotionState(float(angle[0]), float(rate[0]), float(accel[0]))

    def profile_rate_dps(self, t_s: float) -> float:
        """The rate the controller commands at t_s (its VEL): the ramps, no ringing or ripple.
        An open-loop stepper controller knows its pulse rate, not the table's."""
        t0_s, _, rate0_dps, accel_dps2, _, _ = self._segment_at(t_s)
        return float(rate0_dps + accel_dps2 * max(t_s - t0_s, 0.0))

    def is_accelerating(self, t_s: float) -> bool:
        """True inside a ramp (the controller's own acceleration, not ringing or ripple)."""
        return self._segment_at(t_s)[3] != 0.0

    def settled(self, t_s: float) -> bool:
        """Not ramping, and the settling transient's envelope is below settle_tolerance_dps."""
        t0, _, _, accel, transient, _ = self._segment_at(t_s)
        envelope_dps = abs(transient) * math.exp(-max(t_s - t0, 0.0) / self.settle_tau_s)
        return accel == 0.0 and envelope_dps <= self.settle_tolerance_dps

    def moving(self, t_s: float) -> bool:
        """MVG: True until the last command has brought the table to rest."""
        return t_s < self.arrival_s() or float(self._snapshot[-1, 2]) != 0.0

    def arrival_s(self) -> float:
        """Simulated time at which the last command reaches its rate or position."""
        return float(self._snapshot[-1, 0])

    @property
    def settle_time_s(self) -> float:
        """Worst-case time after arrival until settled (full transient amplitude)."""
        if self.settle_amplitude_dps <= self.settle_tolerance_dps:
            return 0.0
        return self.settle_tau_s * math.log(self.settle_amplitude_dps / self.settle_tolerance_dps)

    # -- planning (callers hold the lock) -------------------------------------------------

    def _segment_at(self, t_s: float) -> np.ndarray:
        seg = self._snapshot
        idx = max(int(np.searchsorted(seg[:, 0], t_s, side="right")) - 1, 0)
        return seg[idx]

    def _start_plan(self, at_s: float | None = None) -> tuple[float, float, float]:
        """Cut the plan at at_s (now if None); return (t_s, angle_deg, rate_dps) to continue
        from."""
        # At the time asked for, but never at or before a time the WIMU has already sampled.
        now_s = max(self.clock.now_s() if at_s is None else at_s,
                    math.nextafter(self.sampled_until_s, math.inf))
        state = self.state_at(now_s)
        self._segments = [s for s in self._segments if s[0] < now_s] or self._segments[:1]
        # Keep the segment covering now_s - history_s and everything after it.
        oldest_s = now_s - self.history_s
        while len(self._segments) > 1 and self._segments[1][0] <= oldest_s:
            self._segments.pop(0)
        return now_s, state.angle_deg, state.rate_dps

    def _plan_ramp(
        self, t_s: float, angle_deg: float, v0_dps: float, v1_dps: float,
        accel_dps2: float, decel_dps2: float,
    ) -> tuple[float, float]:
        """Append ramp segments from v0 to v1; through zero it decelerates then accelerates."""
        legs = [(v0_dps, 0.0), (0.0, v1_dps)] if v0_dps * v1_dps < 0 else [(v0_dps, v1_dps)]
        for start_dps, end_dps in legs:
            delta_dps = end_dps - start_dps
            if delta_dps == 0.0:
                continue
            slowing = abs(end_dps) < abs(start_dps)
            a_dps2 = math.copysign(decel_dps2 if slowing else accel_dps2, delta_dps)
            duration_s = delta_dps / a_dps2
            self._segments.append((t_s, angle_deg, start_dps, a_dps2, 0.0, 0.0))
            angle_deg += (start_dps + end_dps) / 2.0 * duration_s
            t_s += duration_s
        return t_s, angle_deg

    def _plan_hold(self, t_s: float, angle_deg: float, rate_dps: float, change_dps: float) -> None:
        # The overshoot follows the direction of the change; a small change cannot ring more
        # than itself.
        transient_dps = math.copysign(min(self.settle_amplitude_dps, abs(change_dps)), change_dps)
        ripple_dps = self.ripple_dps if rate_dps != 0.0 else 0.0
        self._segments.append((t_s, angle_deg, rate_dps, 0.0, transient_dps, ripple_dps))
        self._publish()

    def _publish(self) -> None:
        # One atomic reference swap: readers on other threads never see a half-built plan.
        self._snapshot = np.array(self._segments, dtype=float)
