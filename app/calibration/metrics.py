"""Figures of merit of a fitted line (definitions in docs/architecture.md)."""
from __future__ import annotations

import numpy as np

from app.contracts.calibration import Estimate, RadiusShare

from .fit import wls_line


def nonlinearity_pct_fs(residual_lsb: np.ndarray, sensitivity: float, range_min: float,
                        range_max: float) -> tuple[float, float] | None:
    """(max, rms) |residual| as % of the full-scale output span; None for a zero span."""
    span_lsb = abs(sensitivity) * (range_max - range_min)
    if not span_lsb > 0:
        return None
    residual_lsb = np.asarray(residual_lsb, dtype=np.float64)
    return (float(100 * np.max(np.abs(residual_lsb)) / span_lsb),
            float(100 * np.sqrt(np.mean(residual_lsb ** 2)) / span_lsb))


def asymmetry_pct(x: np.ndarray, y: np.ndarray, sigma: np.ndarray) -> Estimate | None:
    """100 (S+ - S-) / mean(S+, S-), each slope fitted on one sign; the zero step joins both.

    None when either side has fewer than two distinct stimuli. The stderr treats S+ and S- as
    independent (they share only the zero step).
    """
    x, y, sigma = (np.asarray(a, dtype=np.float64) for a in (x, y, sigma))
    sides = [x >= 0, x <= 0]
    if any(np.unique(x[s]).size < 2 for s in sides):
        return None
    plus, minus = (wls_line(x[s], y[s], sigma[s]) for s in sides)
    mean = (plus.sensitivity + minus.sensitivity) / 2
    value = 100 * (plus.sensitivity - minus.sensitivity) / mean
    # d(value)/dS+ = 100 * S- / mean^2, d(value)/dS- = -100 * S+ / mean^2
    stderr = 100 / mean ** 2 * np.hypot(minus.sensitivity * plus.sensitivity_stderr,
                                        plus.sensitivity * minus.sensitivity_stderr)
    return Estimate(float(value), float(abs(stderr)))


def ratio(numerator: Estimate, denominator: Estimate) -> Estimate:
    """numerator / denominator with first-order independent error propagation."""
    value = numerator.value / denominator.value
    rel = np.hypot(numerator.stderr / numerator.value, denominator.stderr / denominator.value)
    return Estimate(float(value), float(abs(value) * rel))


def bias_input_units(offset: Estimate, sensitivity: Estimate,
                     nominal_offset_lsb: float) -> Estimate:
    """The zero-input error, in input units, of a unit read with the nominal zero code."""
    value = (offset.value - nominal_offset_lsb) / sensitivity.value
    rel_sens = sensitivity.stderr / sensitivity.value
    stderr = np.hypot(offset.stderr / sensitivity.value, value * rel_sens)
    return Estimate(float(value), float(abs(stderr)))


def radius_share(sensitivity: Estimate, radius_m: float,
                 radius_tolerance_m: float) -> RadiusShare:
    """Share of the sensitivity variance that a radius error brings.

    x is proportional to r, so a radius error dr scales the fitted sensitivity by dr / r.
    """
    radius_stderr = abs(sensitivity.value) * radius_tolerance_m / radius_m
    total = float(np.hypot(sensitivity.stderr, radius_stderr))
    return RadiusShare(radius_m=radius_m, radius_tolerance_m=radius_tolerance_m,
                       sensitivity_stderr_from_radius=float(radius_stderr),
                       sensitivity_stderr_total=total,
                       radius_share_of_variance=(float(radius_stderr ** 2 / total ** 2)
                                                 if total > 0 else 0.0))
