"""The calibration engine: pure functions on numpy arrays, no I/O (docs/calibration.md).

    calibrate_run(run, method="robust", ...) -> [ChannelCalibration]   a run's channels
    apply(calibration, codes) -> physical                             the reference conversion
    azimuth_errors(steps, stops, column, datasheet, calibrated)       Table III validation

The records it returns are app.contracts.calibration.ChannelCalibration.
"""
from app.contracts.calibration import ChannelCalibration

from .apply import apply
from .engine import (
           ALGORITHM_VERSION,
           CalibrationError,
           calibrate_channel,
           calibrate_run,
           run_stimuli,
)
from .validation import azimuth_errors

__all__ = ["ALGORITHM_VERSION", "CalibrationError", "ChannelCalibration", "apply",
           "azimuth_errors", "calibrate_channel", "calibrate_run", "run_stimuli"]
