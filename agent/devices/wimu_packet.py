"""The Tyndall base station's re-formatted IMU payload (our design: docs/wimu-packet.md).

30 bytes, big-endian (TinyOS nx_ types): unit id, sequence number, then the 13 raw codes in
interfaces.CHANNELS order. Also the paper's range check: a packet with any code outside its
sensor's logical range is discarded whole.

Scalar `encode_payload`/`decode_payload` are for tests and the simulator's odd packet; the
base station reader uses the vectorised `decode_payloads` + `range_reject_reasons`.
"""
from __future__ import annotations

import numpy as np
import numpy.typing as npt

from agent.devices.interfaces import WimuSample
from app.contracts.channels import CHANNEL_NAMES
from app.contracts.channels import TEMP_SENSITIVITY_LSB_PER_DEGC as TEMP_SENSITIVITY_LSB_PER_DEGC
from app.contracts.channels import TEMP_ZERO_DEGC_CODE as TEMP_ZERO_DEGC_CODE

# AM type of the IMU payload. Not public for the Tyndall firmware: our choice ('W').
WIMU_AM_TYPE = 0x57

# Per channel: (wire type, lowest valid code, highest valid code).
# - ADXL345 in 10-bit +-2 g mode: signed codes -512..511.
# - Gyro outputs through the 12-bit ADC (2.5 V reference): 0..4095.
# - HMC5843: 12-bit signed -2048..2047; it reads -4096 on overflow, which is rejected.
# - Temperature: 12-bit ADC code of an analog sensor (assumed TMP36-like: 500 mV at 0 degC,
#   10 mV/degC; the transfer is in app/contracts/channels.py, re-exported above for the
#   simulator); valid = a plausible -40..+85 degC.
TEMP_VALID_DEGC = (-40.0, 85.0)
_TEMP_CODE_RANGE = (
    int(np.ceil(TEMP_ZERO_DEGC_CODE + TEMP_SENSITIVITY_LSB_PER_DEGC * TEMP_VALID_DEGC[0])),
    int(np.floor(TEMP_ZERO_DEGC_CODE + TEMP_SENSITIVITY_LSB_PER_DEGC * TEMP_VALID_DEGC[1])))

_ACC = (">i2", -512, 511)
_GYRO = (">u2", 0, 4095)
_MAG = (">i2", -2048, 2047)
_FIELDS: dict[str, tuple[str, int, int]] = {
    "acc_x": _ACC, "acc_y": _ACC, "acc_z": _ACC,
    "gyro_x_440": _GYRO, "gyro_y_440": _GYRO, "gyro_z_440": _GYRO,
    "gyro_x_2000": _GYRO, "gyro_y_2000": _GYRO, "gyro_z_2000": _GYRO,
    "mag_x": _MAG, "mag_y": _MAG, "mag_z": _MAG,
    "temp": (">u2", *_TEMP_CODE_RANGE),
}
assert tuple(_FIELDS) == CHANNEL_NAMES, "payload fields must follow interfaces.CHANNELS"

PAYLOAD_DTYPE = np.dtype([("unit_id", ">u2"), ("sequence", ">u2")]
                         + [(name, wire) for name, (wire, _, _) in _FIELDS.items()])
PAYLOAD_BYTES = PAYLOAD_DTYPE.itemsize  # 30

# Logical range of each channel, in CHANNELS order.
CODE_MIN = np.array([lo for _, lo, _ in _FIELDS.values()], dtype=np.int32)
CODE_MAX = np.array([hi for _, _, hi in _FIELDS.values()], dtype=np.int32)
CODE_RANGES: dict[str, tuple[int, int]] = {name: (lo, hi) for name, (_, lo, hi) in _FIELDS.items()}


class PayloadError(ValueError):
    """A payload of the wrong size or with codes that do not fit their wire type."""


def _wire_limits(name: str) -> tuple[int, int]:
    info = np.iinfo(np.dtype(_FIELDS[name][0]))
    return int(info.min), int(info.max)


def encode_payloads(unit_id: int, sequences: np.ndarray, codes: np.ndarray) -> bytes:
    """Many payloads of one unit, concatenated (PAYLOAD_BYTES each).

    `codes` is (n, 13) in CHANNELS order. A code may be outside its logical range (the
    simulator's out-of-range fault) but must fit the wire type, or PayloadError is raised.
    """
    codes = np.asarray(codes)
    sequences = np.asarray(sequences)
    if codes.ndim != 2 or codes.shape[1] != len(CHANNEL_NAMES):
        raise PayloadError(f"codes of shape {codes.shape}: expected (n, {len(CHANNEL_NAMES)})")
    if sequences.shape != (codes.shape[0],):
        raise PayloadError(f"sequences of shape {sequences.shape}: expected ({codes.shape[0]},)")
    records = np.empty(codes.shape[0], dtype=PAYLOAD_DTYPE)
    records["unit_id"] = _checked("unit_id", unit_id, 0, 0xFFFF)
    records["sequence"] = sequences & 0xFFFF
    for column, name in enumerate(CHANNEL_NAMES):
        lo, hi = _wire_limits(name)
        records[name] = _checked(name, codes[:, column], lo, hi)
    return records.tobytes()


def _checked(name: str, values: npt.ArrayLike, lo: int, hi: int) -> np.ndarray:
    values_arr = np.asarray(values)
    if values_arr.size and (values_arr.min() < lo or values_arr.max() > hi):
        raise PayloadError(f"{name} code outside {lo}..{hi}, the range its wire type carries")
    return values_arr


def encode_payload(unit_id: int, seq: int, codes: npt.ArrayLike) -> bytes:
    """One payload: unit id, sequence number (wrapped to 16 bits), 13 codes."""
    return encode_payloads(unit_id, np.array([seq]), np.asarray(codes).reshape(1, -1))


def decode_payloads(payloads: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unit_id, sequence, codes (n, 13) int32) from concatenated PAYLOAD_BYTES payloads."""
    if len(payloads) % PAYLOAD_BYTES:
        raise PayloadError(f"{len(payloads)} payload bytes: expected a multiple of "
                           f"{PAYLOAD_BYTES}")
    records = np.frombuffer(payloads, dtype=PAYLOAD_DTYPE)
    codes = np.empty((records.shape[0], len(CHANNEL_NAMES)), dtype=np.int32)
    for column, name in enumerate(CHANNEL_NAMES):
        codes[:, column] = records[name]
    return (records["unit_id"].astype(np.int32), records["sequence"].astype(np.int32), codes)


def decode_payload(payload: bytes) -> WimuSample:
    """One payload as a WimuSample (no range check: see `range_reject_reasons`)."""
    if len(payload) != PAYLOAD_BYTES:
        raise PayloadError(f"WIMU payload of {len(payload)} bytes: expected {PAYLOAD_BYTES}")
    unit_ids, sequences, codes = decode_payloads(payload)
    return WimuSample(int(unit_ids[0]), int(sequences[0]), codes[0])


def range_reject_reasons(codes: np.ndarray) -> list[tuple[int, str]]:
    """(row, "range:<channel>") for every row of (n, 13) codes with a code out of range.

    A row is named by its first offending channel in CHANNELS order, so each rejected
    packet is counted once.
    """
    bad = (codes < CODE_MIN) | (codes > CODE_MAX)
    rows = np.flatnonzero(bad.any(axis=1))
    first = bad[rows].argmax(axis=1)
    return [(int(row), f"range:{CHANNEL_NAMES[col]}") for row, col in zip(rows, first, strict=True)]
