"""Expanded uncertainties (coverage factor k = 2, about 95 % for a normal distribution) of a
calibration's values, as certificates and verifications quote them.

A record of layout 2 carries GUM budgets (app/calibration/budget.py) for its sensitivity and
zero offset: their combined standard and expanded (k = 2) uncertainties, Type A and Type B,
are the ones quoted. Any other value, or an older record without budgets, is quoted at k
times its stated standard uncertainty (the fit's standard error). This module is the one
place that says so. A value with no stated uncertainty has no expanded one (None), never zero.
"""
from __future__ import annotations

import math

from app.contracts.calibration import ChannelCalibration

COVERAGE_FACTOR = 2.0


def standard(record: ChannelCalibration, quantity: str) -> float | None:
    """The standard uncertainty of `quantity` (a record field: zero_offset_lsb, sensitivity,
    asymmetry_pct, bias, cross_axis_pct, gain_ratio_440_2000), or None when none is stated."""
    budget = record.budget(quantity)
    if budget is not None:
        return budget.combined_standard
    if quantity == "zero_offset_lsb":
        return record.zero_offset_stderr
    if quantity == "sensitivity":
        return record.sensitivity_stderr
    if quantity == "asymmetry_pct":
        return record.asymmetry_stderr
    part = getattr(record, quantity, None)
    return getattr(part, "stderr", None)


def expanded(record: ChannelCalibration, quantity: str) -> float | None:
    budget = record.budget(quantity)
    if budget is not None:
        return budget.expanded
    u = standard(record, quantity)
    return None if u is None or not math.isfinite(u) else COVERAGE_FACTOR * u


def combined(*expanded_uncertainties: float | None) -> float | None:
    """Root sum of squares of independent expanded uncertainties (one coverage factor)."""
    if any(u is None for u in expanded_uncertainties):
        return None
    return math.sqrt(math.fsum(u * u for u in expanded_uncertainties if u is not None))
