"""The unit model: one calibration per unit from the runs of its plan (docs/calibration.md).

    fit_unit(runs, records, plan=None) -> UnitCalibration     the joint fit
    apply_unit(unit_calibration, codes) -> values              raw codes -> physical units
    imucal_calibration_info(unit_calibration, gyro_range)      imucal's turntable JSON

The record is app.contracts.unit_calibration.UnitCalibration; the plan
app.contracts.plan.CalibrationPlan.
"""
from .apply import apply_unit, triad_matrix
from .fit import IncompleteUnit, UnitFitError, fit_unit, fit_unit_with_pairs, plan_coverage
from .imucal import imucal_calibration_info

__all__ = ["IncompleteUnit", "UnitFitError", "apply_unit", "fit_unit", "fit_unit_with_pairs",
           "imucal_calibration_info",
           "plan_coverage", "triad_matrix"]
