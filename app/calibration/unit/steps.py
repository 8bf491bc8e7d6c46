"""The plan's runs as one table of steps on one clock, with each step's physical stimulus.

For every step of every run: its mid-time and duration (seconds since the first run's start,
from run.json `started_at` plus the WIMU's own `t_s`), the rate and specific force it applied
in the unit's own axes (app.contracts.orientation: v_unit = R v_table; a level table: +1 g up,
w^2 r / g0 inward at a radius), and per channel the step statistics of the per-channel engine
(glitch screening and standard error as app.calibration.step_stats, for all channels and
windows at once: window_stats.py; saturated when PINNED_FRACTION of the samples sit on a
datasheet rail — the engine's run-wide rule, the run's own extreme codes shared by two steps,
misfires on a run of two levels, such as a rotation between rests, where the rests are the
minimum).

A long dwell is cut into windows of about WINDOW_S (each keeps its step's index): the bias
walks within a 12 s static dwell, and the unit model follows it in time, so the bias at the
end of the plan is read from the last second, not from the middle of the last dwell.

`started_at` is wall time: with a simulator running faster than real time the gaps between
runs are wall gaps, shorter than the unit's own time (docs/calibration.md says what follows).
A run.json without a parseable `started_at` is refused (RunDirError-style ValueError).
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import numpy as np

from app.contracts.orientation import Mount
from app.contracts.rundir import RunData, StepData

from ..datasheet import CODE_RAILS, channel_axis_family
from ..stimulus import centripetal_g, dwell_rate_dps
from .window_stats import window_statistics

WINDOW_S = 1.0


@dataclass(frozen=True)
class RunSteps:
    run_id: str
    stimulus: str
    mount: Mount
    t_s: np.ndarray             # (steps,) mid-times on the plan's clock
    dur_s: np.ndarray           # (steps,)
    omega_dps: np.ndarray       # (steps, 3) in unit axes
    force_g: np.ndarray         # (steps, 3) in unit axes
    table_rate_dps: np.ndarray  # (steps,)
    mean_lsb: np.ndarray        # (steps, channels)
    var_lsb2: np.ndarray        # (steps, channels) squared standard errors
    usable: np.ndarray          # (steps, channels) bool: samples left and not saturated
    step_index: np.ndarray      # (steps,) the run's own step indices


def started_at_s(run: RunData) -> float:
    text = run.header.get("started_at")
    try:
        return datetime.fromisoformat(str(text)).timestamp()
    except ValueError:
        raise ValueError(f"{run.path / 'run.json'}: started_at {text!r}: expected an ISO 8601 "
                         "time (the unit model places runs on one clock)") from None


def _windows(step: StepData) -> list[StepData]:
    count = max(1, int((step.t_s[-1] - step.t_s[0]) // WINDOW_S))
    if count == 1:
        return [step]
    edges = step.t_s[0] + (step.t_s[-1] - step.t_s[0]) * np.arange(1, count) / count
    cuts = np.searchsorted(step.t_s, edges)
    return [StepData(step.index, step.commanded_rate_dps, t, r, c) for t, r, c in
            zip(np.split(step.t_s, cuts), np.split(step.table_rate_dps, cuts),
                np.split(step.codes, cuts), strict=True)]


def run_steps(run: RunData, origin_s: float) -> RunSteps:
    """One run's steps; `origin_s` is the plan's clock zero (epoch seconds)."""
    header = run.header
    stimulus = str(header["stimulus"])
    mount = Mount.parse(str(header.get("orientation") or "+z"))
    to_unit = mount.table_to_unit()
    start_s = started_at_s(run) - origin_s
    steps = [window for s in run.steps if s.t_s.size for window in _windows(s)]
    rates = np.array([dwell_rate_dps(s.table_rate_dps, s.commanded_rate_dps)[0]
                      for s in steps])
    radius_m = float(header.get("radius_m") or 0.0) if stimulus == "centripetal" else 0.0
    inward_g = np.array([centripetal_g(r, radius_m, 1) for r in rates]) if radius_m else \
        np.zeros(rates.size)
    omega = np.column_stack((np.zeros_like(rates), np.zeros_like(rates), rates)) @ to_unit.T
    force = np.column_stack((inward_g, np.zeros_like(rates), np.ones_like(rates))) @ to_unit.T
    rails = [CODE_RAILS.get(channel_axis_family(c.name)[1]) for c in run.channels]
    mean, var, usable = window_statistics([s.codes for s in steps], rails)
    first = np.array([s.t_s[0] for s in steps])
    last = np.array([s.t_s[-1] for s in steps])
    return RunSteps(run_id=str(header.get("run_id") or run.path.name), stimulus=stimulus,
                    mount=mount, t_s=start_s + (first + last) / 2, dur_s=last - first,
                    omega_dps=omega, force_g=force, table_rate_dps=rates, mean_lsb=mean,
                    var_lsb2=var, usable=usable,
                    step_index=np.array([s.index for s in steps], dtype=int))
