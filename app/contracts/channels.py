"""The WIMU's channels: name, kind and unit, in the order of every sample, run.json and CSV.

The kinds are the vocabulary a run.json header uses (docs/run-directory.md, "Channel kinds"):
each stimulus calibrates the channels of one kind (app/calibration/stimulus.py).
"""
from __future__ import annotations

# kind -> the physical unit its calibrated values are in.
KIND_UNITS: dict[str, str] = {
    "accelerometer": "g",
    "gyroscope": "deg/s",
    "magnetometer": "gauss",
    "temperature": "degC",
}

CHANNELS: tuple[tuple[str, str, str], ...] = (
    ("acc_x", "accelerometer", "g"),
    ("acc_y", "accelerometer", "g"),
    ("acc_z", "accelerometer", "g"),
    ("gyro_x_440", "gyroscope", "deg/s"),
    ("gyro_y_440", "gyroscope", "deg/s"),
    ("gyro_z_440", "gyroscope", "deg/s"),
    ("gyro_x_2000", "gyroscope", "deg/s"),
    ("gyro_y_2000", "gyroscope", "deg/s"),
    ("gyro_z_2000", "gyroscope", "deg/s"),
    ("mag_x", "magnetometer", "gauss"),
    ("mag_y", "magnetometer", "gauss"),
    ("mag_z", "magnetometer", "gauss"),
    ("temp", "temperature", "degC"),
)
CHANNEL_NAMES: tuple[str, ...] = tuple(name for name, _, _ in CHANNELS)

# The temperature channel's nominal transfer: a 12-bit ADC code of an analog sensor on a 2.5 V
# reference, assumed TMP36-like (500 mV at 0 degC, 10 mV/degC; docs/wimu-packet.md). Nominal,
# not calibrated: a unit's own sensor may read a degree or two off.
TEMP_ZERO_DEGC_CODE = 0.5 / 2.5 * 4096           # 819.2 lsb at 0 degC
TEMP_SENSITIVITY_LSB_PER_DEGC = 0.010 / 2.5 * 4096  # 16.384 lsb/degC


def nominal_temperature_degC(code_lsb: float) -> float:
    """The temperature channel's code in degC by the nominal transfer above."""
    return (code_lsb - TEMP_ZERO_DEGC_CODE) / TEMP_SENSITIVITY_LSB_PER_DEGC
