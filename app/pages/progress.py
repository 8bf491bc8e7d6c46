"""How far a run is, and how long it has left, from its profile's step table.

A step takes its ramp (|change of rate| / the table's acceleration), the controller's settle
time, then its dwell; the acceleration, settle time and move speed are what the stored programs
set (app.contracts.profiles). The estimate of what is left is scaled by how fast the run has
actually gone, so a slower table, or a simulated one at a time-scale, still gets an honest
figure once a step has completed.
"""
from __future__ import annotations

from dataclasses import dataclass

from app.contracts.profiles import PROGRAM_ACCEL_DPS2, PROGRAM_MOVE_RATE_DPS, PROGRAM_SETTLE_S


def step_durations_s(steps: list[dict]) -> list[float]:
    durations, rate_dps, angle_deg = [], 0.0, 0.0
    for step in steps:
        if step.get("stop_angle_deg") is not None:  # a position move, then a pause
            move_s = abs(step["stop_angle_deg"] - angle_deg) / PROGRAM_MOVE_RATE_DPS
            angle_deg = step["stop_angle_deg"]
            durations.append(move_s + PROGRAM_SETTLE_S + step["dwell_s"])
            continue
        ramp_s = abs(step["commanded_rate_dps"] - rate_dps) / PROGRAM_ACCEL_DPS2
        durations.append(ramp_s + PROGRAM_SETTLE_S + step["dwell_s"])
        rate_dps = step["commanded_rate_dps"]
    return durations


def nominal_duration_s(steps: list[dict]) -> float:
    return sum(step_durations_s(steps))


@dataclass(frozen=True)
class Progress:
    steps_done: int
    steps_total: int
    fraction: float               # 0..1, by nominal time, for the progress bar
    remaining_s: float

    @property
    def percent(self) -> int:
        return round(100 * self.fraction)


def run_progress(steps: list[dict], steps_done: int, elapsed_s: float | None) -> Progress:
    durations = step_durations_s(steps)
    total_s = sum(durations)
    done_s = sum(durations[:steps_done])
    fraction = done_s / total_s if total_s > 0 else 0.0
    remaining_nominal_s = total_s - done_s
    if elapsed_s and done_s > 0:
        remaining_s = remaining_nominal_s * elapsed_s / done_s
    else:
        remaining_s = remaining_nominal_s
    return Progress(steps_done, len(steps), min(fraction, 1.0), max(remaining_s, 0.0))
