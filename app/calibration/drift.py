"""A run's steps as the drift fit sees them: windows in time, each with its temperature.

Every step in the linear range is one observation at its mid-time; a zero-stimulus step (the
start, the end and each return to zero) is cut into WINDOW_S windows, so the bias is followed
through the dwells where nothing else moves it. The temperature channel, where the run has
one, is converted by its datasheet line (docs/hardware.md) per window and per step.
"""
from __future__ import annotations

import numpy as np

from app.contracts.calibration import Drift, Estimate, Temperature
from app.contracts.rundir import RunData

from .datasheet import TEMP_LSB_PER_DEGC, TEMP_ZERO_DEGC_LSB
from .step_stats import StepStats, glitch_mask, step_statistics
from .walk import WINDOW_S, DriftFit, drift_line

TEMP_CHANNEL = "temp"


def temperature_degC(codes: np.ndarray) -> np.ndarray:
    """Temperature channel codes to degC by the datasheet transfer (500 mV at 0 degC, 10 mV/degC,
    12-bit ADC on 2.5 V)."""
    return (np.asarray(codes, dtype=np.float64) - TEMP_ZERO_DEGC_LSB) / TEMP_LSB_PER_DEGC


def _temp_column(run: RunData) -> int | None:
    return next((i for i, c in enumerate(run.channels) if c.name == TEMP_CHANNEL), None)


def step_temperatures_degC(run: RunData) -> np.ndarray | None:
    """Each step's median temperature (a median ignores glitch codes); None without the
    channel, NaN for a step without samples. Once per run: every channel's fit uses it."""
    column = _temp_column(run)
    if column is None:
        return None
    return np.array([float(np.median(temperature_degC(s.codes[:, column])))
                     if s.codes.shape[0] else np.nan for s in run.steps])


def run_temperature(step_temps_degC: np.ndarray | None) -> Temperature | None:
    """Mean, min and max of the steps' temperatures."""
    if step_temps_degC is None or not np.isfinite(step_temps_degC).any():
        return None
    finite = step_temps_degC[np.isfinite(step_temps_degC)]
    return Temperature(mean_degC=float(finite.mean()), min_degC=float(finite.min()),
                       max_degC=float(finite.max()))


def _windows(t_s: np.ndarray) -> list[np.ndarray]:
    """Index arrays of about WINDOW_S each over one step's samples."""
    count = max(1, int((t_s[-1] - t_s[0]) // WINDOW_S)) if t_s.size else 1
    return np.array_split(np.arange(t_s.size), count)


def step_mid_times_s(run: RunData) -> np.ndarray:
    return np.array([s.t_s.mean() if s.t_s.size else np.nan for s in run.steps])


def detrended_means(run: RunData, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Step means less the bias read at the zero-stimulus steps (linear in time between
    them), for finding the linear range: a walk of a few tenths of an lsb between steps far
    apart in time is not nonlinearity. Unchanged with fewer than two zero steps."""
    mid_s = step_mid_times_s(run)
    zero = (x == 0) & np.isfinite(y) & np.isfinite(mid_s)
    if zero.sum() < 2:
        return y
    return np.asarray(y - np.interp(mid_s, mid_s[zero], y[zero]) + y[zero].mean())


def fit_drift(run: RunData, column: int, x: np.ndarray, stats: list[StepStats],
              used: np.ndarray, step_temps_degC: np.ndarray | None) -> DriftFit:
    """The drift-aware line through the used steps of one channel (app/calibration/walk.py)."""
    rows: list[tuple[float, float, float, float, float, float]] = []
    for i in np.flatnonzero(used):
        step = run.steps[i]
        temp = float(step_temps_degC[i]) if step_temps_degC is not None else np.nan
        if x[i] != 0:
            rows.append((float(step.t_s.mean()), float(np.ptp(step.t_s)), float(x[i]),
                         stats[i].mean_lsb, stats[i].stderr_lsb ** 2, temp))
            continue
        codes = step.codes[:, column]
        keep = ~glitch_mask(codes)
        t_s, codes = step.t_s[keep], codes[keep]
        parts = [p for p in _windows(t_s) if p.size >= 2]
        for part, stat in zip(parts, step_statistics([codes[p] for p in parts]), strict=True):
            rows.append((float(t_s[part].mean()), float(np.ptp(t_s[part])), 0.0, stat.mean_lsb,
                         stat.stderr_lsb ** 2, temp))
    table = np.array(sorted(rows))
    temps = table[:, 5] if step_temps_degC is not None else None
    return drift_line(table[:, 0], table[:, 1], table[:, 2], table[:, 3], table[:, 4], temps)


def drift_record(fit: DriftFit) -> Drift:
    def estimate(pair: tuple[float, float] | None) -> Estimate | None:
        return Estimate(*pair) if pair is not None else None
    return Drift(walk_lsb_per_rts=fit.walk_lsb_per_rts,
                 birge_ratio=fit.birge_ratio if np.isfinite(fit.birge_ratio) else None,
                 tempco_lsb_per_degC=estimate(fit.tempco_lsb_per_degC),
                 offset_25c_lsb=estimate(fit.offset_25c_lsb))


def poor_fit_flag(fit: DriftFit) -> str | None:
    if not fit.poor_fit:
        return None
    return (f"poor fit: chi2/dof = {fit.chi2:.1f}/{fit.dof} is beyond chance with the drift "
            f"model; uncertainties scaled by the Birge ratio {fit.birge_ratio:.2f}")
