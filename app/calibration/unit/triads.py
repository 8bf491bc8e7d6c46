"""A triad's model fitted over the plan's runs, output by output, with its full covariance.

Each output i of a triad is one walk_gls fit over every step of every run that excites it:

    gyro:          raw_i = u_i(t) + sum_k A_ik w_k + sum_k G_ik a_k + c_i (w_i / 1000)^3
    accelerometer: raw_i = u_i(t) + sum_k A_ik a_k

with w and a the step's rate and specific force in the unit's axes (steps.py), u_i the
walking bias. Then K_i = A_ii, M_ij = A_ij / A_ii, b_i = u_i at the end of the plan, and the
covariance follows by the Jacobian of that change of variables (delta method; A_ii is ~4000
standard errors from zero, so the linearisation is exact to ~1e-4 of a sigma). Outputs are
fitted apart: their noise and walks are independent, so the triad's covariance is
block-diagonal by output, and stored whole.

The cubic is a nuisance: with it, K is the tangent scale at zero, not a secant over the
range (a 0.1 % FS cubic would bias a straight line's slope by ~0.06 %, more than the
0.05 % the (1,1,1) check allows). The nonlinearity itself stays per channel.

Which steps: a gyro output uses the rate and static runs' steps that are not saturated and,
where it is the run's aligned output, that its per-channel record kept in the linear range
(a run without such a record, e.g. a single rotation, gives all its unsaturated steps; with
one rate per axis the cubic is not identified and is left out);
the accelerometer uses every static and rate step (gravity only); both use the centripetal runs'
zero-rate steps (a spinning step's stimulus depends on the radius, known only to its
tolerance), so the walk is followed to the end of the plan.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from app.contracts.calibration import ChannelCalibration
from app.contracts.unit_calibration import Triad

from .steps import RunSteps
from .walk import WalkFit, walk_gls

AXES = "xyz"
CUBIC_SCALE_DPS = 1000.0


@dataclass(frozen=True)
class OutputFit:
    """One output's fit: its column in the run tables, its own axis, the walk fit."""

    column: int
    axis: int
    fit: WalkFit
    force_columns: slice          # where the specific-force coefficients sit in beta


def _aligned_used(run: RunSteps, channel: str,
                  records: Mapping[str, Sequence[ChannelCalibration]]) -> np.ndarray | None:
    """The aligned per-channel record's linear range over the run's steps (None: no record)."""
    for record in records.get(run.run_id, ()):
        if record.channel == channel and record.role == "aligned":
            used = {s.index: s.used for s in record.steps}
            return np.array([used.get(int(i), False) for i in run.step_index])
    return None


def gyro_design(run: RunSteps, axis: int) -> np.ndarray:
    cubic = (run.omega_dps[:, axis] / CUBIC_SCALE_DPS) ** 3
    return np.column_stack((run.omega_dps, run.force_g, cubic))


def acc_design(run: RunSteps, axis: int) -> np.ndarray:
    return run.force_g


def _selection(run: RunSteps, sensor: str, channel: str, column: int, axis: int,
               records: Mapping[str, Sequence[ChannelCalibration]]) -> np.ndarray:
    keep = run.usable[:, column].copy()
    if run.stimulus == "centripetal":
        # At rest its stimulus is gravity alone; spinning, it depends on the radius.
        at_rest: np.ndarray = keep & (run.table_rate_dps == 0.0)
        return at_rest
    if run.stimulus not in ("rate", "static"):
        return np.zeros_like(keep)
    if sensor == "acc":
        return keep
    if run.stimulus == "rate" and run.mount.up_axis == AXES[axis]:
        used = _aligned_used(run, channel, records)
        if used is not None:
            keep &= used
    return keep


def cubic_identified(omega_dps: np.ndarray) -> bool:
    """A cubic needs two rates of different size on the output's own axis."""
    own = np.abs(omega_dps[omega_dps != 0])
    return bool(np.unique(np.round(own, 6)).size >= 2)


def fit_output(runs: Sequence[RunSteps], sensor: str, channel: str, column: int, axis: int,
               records: Mapping[str, Sequence[ChannelCalibration]],
               t_ref_s: float) -> OutputFit:
    """One output over the runs; its bias is at t_ref_s (the plan's last sample)."""
    design = gyro_design if sensor.startswith("gyro") else acc_design
    t, y, var, dur, x = [], [], [], [], []
    for run in runs:
        keep = _selection(run, sensor, channel, column, axis, records)
        t.append(run.t_s[keep])
        y.append(run.mean_lsb[keep, column])
        var.append(run.var_lsb2[keep, column])
        dur.append(run.dur_s[keep])
        x.append(design(run, axis)[keep])
    t_all = np.concatenate(t)
    x_all = np.concatenate(x)
    if sensor.startswith("gyro") and not cubic_identified(x_all[:, axis]):
        x_all = x_all[:, :-1]
    order = np.argsort(t_all, kind="stable")
    try:
        fit = walk_gls(t_all[order], np.concatenate(y)[order], np.concatenate(var)[order],
                       np.concatenate(dur)[order], x_all[order], t_ref_s=t_ref_s)
    except ValueError as exc:
        raise ValueError(f"{channel}: {exc}") from None
    return OutputFit(column, axis, fit, slice(3, 6) if sensor.startswith("gyro") else
                     slice(0, 3))


def triad_record(sensor: str, channels: tuple[str, str, str], unit: str,
                 outputs: Sequence[OutputFit]) -> Triad:
    """K, M, G, b of the three outputs, with the covariance carried through the Jacobian."""
    gyro = sensor.startswith("gyro")
    names: list[str] = []
    blocks: list[np.ndarray] = []
    bias, scale, misalignment, g_sens, walk = [], [], np.eye(3), np.zeros((3, 3)), []
    chi2, dof, steps = 0.0, 0, 0
    for out in outputs:
        i, a = out.axis, out.fit.beta[:3]
        others = [j for j in range(3) if j != i]
        # Parameters of this output and the Jacobian from (beta..., level).
        p = out.fit.beta.size
        rows = [np.eye(p + 1)[p]]                         # b_i = level
        k_row = np.zeros(p + 1)
        k_row[i] = 1.0
        rows.append(k_row)
        for j in others:
            m_row = np.zeros(p + 1)
            m_row[j], m_row[i] = 1.0 / a[i], -a[j] / a[i] ** 2
            rows.append(m_row)
            misalignment[i, j] = a[j] / a[i]
        axis = AXES[i]
        names += [f"b_{axis}", f"K_{axis}", *(f"M_{axis}{AXES[j]}" for j in others)]
        if gyro:
            for k in range(3):
                g_row = np.zeros(p + 1)
                g_row[3 + k] = 1.0
                rows.append(g_row)
            names += [f"G_{axis}{AXES[k]}" for k in range(3)]
            g_sens[i] = out.fit.beta[3:6]
        jacobian = np.array(rows)
        blocks.append(jacobian @ out.fit.covariance @ jacobian.T)
        bias.append(out.fit.level)
        scale.append(float(a[i]))
        walk.append(out.fit.q_lsb_per_rts)
        chi2 += out.fit.chi2
        dof += out.fit.dof
        steps += out.fit.n
    size = sum(b.shape[0] for b in blocks)
    covariance = np.zeros((size, size))
    at = 0
    for block in blocks:
        covariance[at:at + block.shape[0], at:at + block.shape[0]] = block
        at += block.shape[0]
    return Triad(
        sensor=sensor, channels=channels, unit=unit, bias_lsb=_vector(bias),
        scale_lsb_per_unit=_vector(scale), misalignment=_matrix(misalignment),
        g_sensitivity_lsb_per_g=_matrix(g_sens) if gyro else None, parameters=tuple(names),
        covariance=tuple(tuple(float(v) for v in row) for row in covariance),
        walk_lsb_per_rts=_vector(walk), chi2=float(chi2), dof=dof, steps_used=steps)


def _vector(values: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


def _matrix(m: np.ndarray) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                    tuple[float, float, float]]:
    return (_vector(m[0]), _vector(m[1]), _vector(m[2]))
