"""A unit calibration as imucal's turntable calibration-info JSON (mad-lab-fau/imucal 2.x).

imucal's TurntableCalibrationInfo (its `cal_type` "Turntable", file format "2.0.0") applies

    acc = R_a^-1 K_a^-1 (raw_acc - b_a)                  [m/s^2]
    gyr = R_g^-1 K_g^-1 (raw_gyr - K_ga acc - b_g)       [deg/s]

which is our model with K_a = K / g0 (lsb per m/s^2), R_a = M, K_g = K, R_g = M,
K_ga = G / g0 (lsb per m/s^2) and the biases as they are: imucal's calibrate() on raw codes
gives what apply_unit gives (acc times g0), to rounding. imucal's file holds one gyroscope, so
a unit has one file per gyro range (`gyro_range` "440" or "2000"); the magnetometer and the
temperature channel have no place in it (the wimucal record and its export carry them), and
`comment` says where the values came from. Nothing of imucal is imported here: the file is
data; tests load it with imucal's own loader.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from app.contracts.unit_calibration import UnitCalibration
from app.contracts.units import STANDARD_GRAVITY_M_S2

IMUCAL_CAL_TYPE = "Turntable"
IMUCAL_FORMAT_VERSION = "2.0.0"


def imucal_calibration_info(calibration: UnitCalibration, gyro_range: str) -> dict[str, Any]:
    """The JSON object of imucal's CalibrationInfo.to_json for one gyro range."""
    sensor = f"gyro_{gyro_range}"
    try:
        gyro = calibration.triad(sensor)
    except KeyError:
        raise ValueError(f"gyro range {gyro_range!r}: expected one of "
                         f"{', '.join(t.sensor.removeprefix('gyro_') for t in calibration.gyro)}"
                         ) from None
    acc = calibration.accelerometer
    g0 = STANDARD_GRAVITY_M_S2
    g_sens = np.array(gyro.g_sensitivity_lsb_per_g or np.zeros((3, 3)))
    return {
        "acc_unit": "m/s^2", "gyr_unit": "deg/s", "from_acc_unit": "lsb",
        "from_gyr_unit": "lsb",
        "comment": (f"wimucal unit calibration of {calibration.device_serial} "
                    f"({calibration.device_model}), plan {calibration.plan}, gyro outputs "
                    f"{', '.join(gyro.channels)}, biases at {calibration.reference_time}, "
                    f"runs {', '.join(r.run_id for r in calibration.runs)}; "
                    f"{calibration.algorithm_version}"),
        "K_a": (np.diag(acc.scale_lsb_per_unit) / g0).tolist(),
        "R_a": np.array(acc.misalignment).tolist(),
        "b_a": list(acc.bias_lsb),
        "K_g": np.diag(gyro.scale_lsb_per_unit).tolist(),
        "R_g": np.array(gyro.misalignment).tolist(),
        "K_ga": (g_sens / g0).tolist(),
        "b_g": list(gyro.bias_lsb),
        "cal_type": IMUCAL_CAL_TYPE,
        "_format_version": IMUCAL_FORMAT_VERSION,
    }
