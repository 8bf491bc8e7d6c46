"""The reference raw -> physical conversion with a stored calibration.

    physical = (code - zero_offset_lsb) / sensitivity

To reimplement it (e.g. in firmware): store zero_offset_lsb and sensitivity from the channel's
calibration.json entry as floats (or as fixed point: q = round(2^k / sensitivity) and
physical = ((code * 2^m - offset_q) * q) >> (k + m)), subtract, then divide (multiply by the
reciprocal). The result is in the calibration's `unit` (deg/s for a gyro, g for an
accelerometer), about the sensor's own positive axis. It is valid between range_min and
range_max; outside them the output is no longer linear (or saturated).
"""
from __future__ import annotations

import numpy as np

from app.contracts.calibration import ChannelCalibration


def apply(calibration: ChannelCalibration, codes: np.ndarray) -> np.ndarray:
    """Codes of one channel -> physical units, with that channel's calibration."""
    return ((np.asarray(codes, dtype=np.float64) - calibration.zero_offset_lsb)
            / calibration.sensitivity)
