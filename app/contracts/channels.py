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
