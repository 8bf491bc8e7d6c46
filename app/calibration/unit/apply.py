"""The reference conversion of a unit: raw codes of every channel -> physical units.

    a   = (K_a M_a)^-1 (raw_acc - b_a)                     g
    w_r = (K_r M_r)^-1 (raw_gyro_r - b_r - G_r a)         deg/s, for each range r
    B   = S (raw_mag - h)                                  gauss
    T   = (raw_temp - zero) / sensitivity                  degC

in that order (the gyros need the calibrated specific force). Columns come out in the order
of the codes given (`channel_names`, default app.contracts.channels.CHANNEL_NAMES). A triad
whose raw code is saturated in a sample (at a rail, or the magnetometer's overflow code)
gives NaN for all three axes of that sample: the matrix mixes them, so one bad input spoils
the three outputs. A gyro sample whose accelerometer is saturated gets NaN too.

Firmware: store per triad the 3x3 matrix (K M)^-1, b and G (floats, or fixed point as
docs/calibration.md says), then subtract, multiply, subtract, multiply; nine multiply-adds
per triad per sample.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from app.contracts.channels import CHANNEL_NAMES
from app.contracts.unit_calibration import Triad, UnitCalibration

from ..datasheet import CODE_RAILS, MAG_OVERFLOW_CODE, MAG_RAILS


def triad_matrix(triad: Triad) -> np.ndarray:
    """(K M)^-1: raw offsets (lsb) to the triad's input (deg/s or g)."""
    km = np.diag(triad.scale_lsb_per_unit) @ np.array(triad.misalignment)
    inverse: np.ndarray = np.linalg.inv(km)
    return inverse


def _columns(names: Sequence[str], wanted: Sequence[str]) -> list[int]:
    missing = [n for n in wanted if n not in names]
    if missing:
        raise ValueError(f"codes lack the channels {', '.join(missing)}; expected columns "
                         f"named {', '.join(names)}")
    return [list(names).index(n) for n in wanted]


def _saturated(raw: np.ndarray, rails: tuple[int, int]) -> np.ndarray:
    flags: np.ndarray = np.any((raw <= rails[0]) | (raw >= rails[1]), axis=1)
    return flags


def apply_unit(calibration: UnitCalibration, codes: np.ndarray,
               channel_names: Sequence[str] = CHANNEL_NAMES) -> np.ndarray:
    """(n, channels) raw codes -> (n, channels) values in KIND_UNITS, NaN where saturated."""
    codes = np.atleast_2d(np.asarray(codes, dtype=np.float64))
    if codes.shape[1] != len(channel_names):
        raise ValueError(f"codes of {codes.shape[1]} columns for {len(channel_names)} channel "
                         "names: expected one column per channel")
    out = np.full(codes.shape, np.nan)
    acc = calibration.accelerometer
    acc_cols = _columns(channel_names, acc.channels)
    raw = codes[:, acc_cols]
    specific_force_g = (raw - np.array(acc.bias_lsb)) @ triad_matrix(acc).T
    specific_force_g[_saturated(raw, CODE_RAILS["acc"])] = np.nan
    out[:, acc_cols] = specific_force_g
    for triad in calibration.gyro:
        cols = _columns(channel_names, triad.channels)
        raw = codes[:, cols]
        g_term = specific_force_g @ np.array(triad.g_sensitivity_lsb_per_g or np.zeros((3, 3))).T
        rate = (raw - np.array(triad.bias_lsb) - g_term) @ triad_matrix(triad).T
        rate[_saturated(raw, CODE_RAILS[triad.sensor])] = np.nan
        out[:, cols] = rate
    mag = calibration.magnetometer
    cols = _columns(channel_names, mag.channels)
    raw = codes[:, cols]
    field = (raw - np.array(mag.hard_iron_lsb)) @ np.array(mag.soft_iron_gauss_per_lsb).T
    field[np.any(raw == MAG_OVERFLOW_CODE, axis=1) | _saturated(raw, MAG_RAILS)] = np.nan
    out[:, cols] = field
    temp = calibration.temperature
    (col,) = _columns(channel_names, (temp.channel,))
    out[:, col] = (codes[:, col] - temp.zero_code_lsb) / temp.sensitivity_lsb_per_degC
    return out
