"""What QA is told: runs that disagree beyond their uncertainty, measured run by run.

Each run at the centre (rate, static) is also fitted alone, output by output, with the walk
the joint fit found for that output: its zero-input level (the walk's state at its last step,
which holds b + G a for a gyro, b + K M a for the accelerometer) and, for a rate run, its
slope on the up axis. Two comparisons, each a difference over its combined standard
uncertainty z (the walk between the two runs, q^2 |dt|, is part of it):

- `same-mounting`: two runs claiming the same mounting and stimulus; their levels and slopes
  must agree. A unit mounted otherwise than recorded (turned over, turned by 90 degrees)
  disagrees by hundreds of sigma.
- `up-down-bias`: a run and its opposite (the same axis up and down); their levels, less the
  fitted force term (G a, or K M a), must agree: the bias the two runs imply. Without the
  g-sensitivity in the model they differ by ~130 sigma (issue 11).

A pair is flagged when |z| > FLAG_Z for any output. `pair_statistics` returns every z for the
Monte Carlo, flagged or not.
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.contracts.unit_calibration import Flag, Triad

from .steps import RunSteps
from .triads import AXES, CUBIC_SCALE_DPS, cubic_identified
from .walk import walk_gls

FLAG_Z = 4.0


@dataclass(frozen=True)
class RunLevel:
    run: RunSteps
    channel: str
    t_s: float
    level: float
    level_var: float
    slope: float | None
    slope_var: float | None


@dataclass(frozen=True)
class PairZ:
    kind: str
    channel: str
    runs: tuple[str, str]
    z: float


def run_level(run: RunSteps, channel: str, column: int, axis: int, q: float,
              keep: np.ndarray) -> RunLevel | None:
    """One run's own fit of one output (None when it has too few usable steps)."""
    columns = []
    if run.stimulus == "rate":
        up = run.omega_dps @ np.eye(3)[AXES.index(run.mount.up_axis)]
        columns.append(up)
        if run.mount.up_axis == AXES[axis] and cubic_identified(up[keep]):
            columns.append((up / CUBIC_SCALE_DPS) ** 3)
    x = np.column_stack(columns) if columns else np.zeros((run.t_s.size, 0))
    x = x[keep]
    if keep.sum() < x.shape[1] + 2 and not (x.shape[1] == 0 and keep.sum() >= 1):
        return None
    if x.shape[1] == 0 and keep.sum() < 2:
        # One static dwell: its mean is the level.
        i = int(np.flatnonzero(keep)[0])
        return RunLevel(run, channel, float(run.t_s[i]), float(run.mean_lsb[i, column]),
                        float(run.var_lsb2[i, column] + q * q * run.dur_s[i] / 12), None, None)
    try:
        fit = walk_gls(run.t_s[keep], run.mean_lsb[keep, column], run.var_lsb2[keep, column],
                       run.dur_s[keep], x, q)
    except ValueError:
        return None   # its usable steps do not excite its slope: nothing to compare
    slope = float(fit.beta[0]) if x.shape[1] else None
    slope_var = float(fit.covariance[0, 0]) if x.shape[1] else None
    return RunLevel(run, channel, float(run.t_s[keep][-1]), fit.level,
                    float(fit.covariance[-1, -1]), slope, slope_var)


def _force_term(triad: Triad, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """The output's force coefficients (lsb per g) and their covariance."""
    name = AXES[axis]
    if triad.g_sensitivity_lsb_per_g is not None:
        coefficients = np.array(triad.g_sensitivity_lsb_per_g[axis])
        names = [f"G_{name}{k}" for k in AXES]
        index = [triad.parameters.index(n) for n in names]
        cov = np.array(triad.covariance)[np.ix_(index, index)]
        return coefficients, cov
    k = triad.scale_lsb_per_unit[axis]
    coefficients = k * np.array(triad.misalignment[axis])
    # The accelerometer's up-down check uses its fitted K M row; its uncertainty is that of
    # K_i (the diagonal term dominates the up-down difference).
    cov = np.zeros((3, 3))
    cov[axis, axis] = triad.stderr(f"K_{name}") ** 2
    return coefficients, cov


def pair_statistics(levels: Sequence[RunLevel], triad: Triad, axis: int,
                    q: float) -> list[PairZ]:
    coefficients, cov = _force_term(triad, axis)
    out = []
    for a, b in itertools.combinations(levels, 2):
        if a.run.stimulus != b.run.stimulus:
            continue
        walk_var = q * q * abs(a.t_s - b.t_s)
        same_up = (a.run.mount.up_axis, a.run.mount.up_sign) == (b.run.mount.up_axis,
                                                                 b.run.mount.up_sign)
        opposite = a.run.mount.up_axis == b.run.mount.up_axis and not same_up
        pair = (a.run.run_id, b.run.run_id)
        if same_up:
            out.append(PairZ("same-mounting", a.channel, pair, (a.level - b.level)
                             / math.sqrt(a.level_var + b.level_var + walk_var)))
            if a.slope is not None and b.slope is not None and a.slope_var and b.slope_var:
                out.append(PairZ("same-mounting", a.channel, pair, (a.slope - b.slope)
                                 / math.sqrt(a.slope_var + b.slope_var)))
        elif opposite:
            delta_a = a.run.force_g[0] - b.run.force_g[0]
            difference = a.level - b.level - coefficients @ delta_a
            variance = a.level_var + b.level_var + walk_var + delta_a @ cov @ delta_a
            out.append(PairZ("up-down-bias", a.channel, pair,
                             difference / math.sqrt(variance)))
    return out


def flags_from(pairs: Sequence[PairZ]) -> tuple[Flag, ...]:
    worst: dict[tuple[str, str, tuple[str, str]], PairZ] = {}
    for pair in pairs:
        key = (pair.kind, pair.channel, pair.runs)
        if abs(pair.z) > FLAG_Z and (key not in worst or abs(pair.z) > abs(worst[key].z)):
            worst[key] = pair
    flags = []
    for pair in worst.values():
        what = ("claim the same mounting but disagree" if pair.kind == "same-mounting"
                else "imply different biases (up against down, g-sensitivity removed)")
        flags.append(Flag(pair.kind, pair.channel, pair.runs, pair.z,
                          f"runs {pair.runs[0]} and {pair.runs[1]} {what} on {pair.channel}: "
                          f"{pair.z:+.1f} combined sigma"))
    return tuple(sorted(flags, key=lambda f: -abs(f.z)))
