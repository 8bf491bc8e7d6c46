"""The calibration of one unit as a unit: a typed, versioned, immutable record.

The engine (app.calibration.unit.fit_unit) builds it from the runs of the unit's calibration
plan (app.contracts.plan); the server stores `to_dict()` as JSON, QA approves or rejects it as
a whole, and `app.calibration.unit.apply_unit(record, codes)` turns raw codes of every channel
into physical units with it (the firmware reference; docs/calibration.md, "The unit model").

Models, raw codes on the left (lsb), all vectors in the unit's own axes:
- each gyro triad (one per range):  raw = b + K M w + G a    (w deg/s, a specific force in g)
- the accelerometer:                raw = b + K M a
- the magnetometer:                 B = S (raw - h)           (B gauss; h hard iron, S soft iron)
- temperature: the datasheet line (not calibrated on a turntable).
K is diagonal (lsb per unit, the scale), M has a unit diagonal (misalignment and cross-axis),
G is lsb per g. `b` is the bias at the end of the plan (the unit's state when it left the
table); the bias random walk the fit measured (`walk_lsb_per_rts`) says how fast it ages.
`covariance` is the full covariance of `parameters` (names in order) of a triad, absolute
(the fit's model includes the walk, so it is not rescaled by chi2).

The record holds no NaN or infinity: a missing figure is None. `FORMAT` names its layout.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from pydantic import TypeAdapter

FORMAT = "wimucal-unit-calibration/1"
ALGORITHM_VERSION = "wimucal-unit/1"
Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]


@dataclass(frozen=True)
class RunRef:
    """One run the record was built from, and the plan items it satisfied."""

    run_id: str
    profile: str
    stimulus: str
    orientation: str
    started_at: str
    plan_items: tuple[str, ...]


@dataclass(frozen=True)
class Triad:
    """A triad's linear model with the full covariance of its parameters."""

    sensor: str                           # "gyro_440" | "gyro_2000" | "acc"
    channels: tuple[str, str, str]        # x, y, z outputs, in that order
    unit: str                             # input unit: deg/s or g
    bias_lsb: Vector3
    scale_lsb_per_unit: Vector3           # diagonal of K
    misalignment: Matrix3                 # M, unit diagonal, rows = outputs
    g_sensitivity_lsb_per_g: Matrix3 | None   # G (gyros only)
    parameters: tuple[str, ...]           # covariance order, e.g. "b_x", "K_x", "M_xy", "G_xz"
    covariance: tuple[tuple[float, ...], ...]
    walk_lsb_per_rts: Vector3             # bias random walk per output, fitted
    chi2: float
    dof: int
    steps_used: int

    def stderr(self, name: str) -> float:
        i = self.parameters.index(name)
        variance = float(self.covariance[i][i])
        return math.sqrt(variance)


@dataclass(frozen=True)
class Magnetometer:
    channels: tuple[str, str, str]
    hard_iron_lsb: Vector3
    soft_iron_gauss_per_lsb: Matrix3      # S: B = S (raw - h)
    field_gauss: float                    # |B| the scale was set to (the plan's local field)
    field_spread_pct: float               # rms of |B| after correction, % of field_gauss
    samples_used: int
    samples_saturated: int                # overflow code or a rail: left out
    aligned_to_unit_axes: bool            # S includes the rotation onto the unit's axes


@dataclass(frozen=True)
class Temperature:
    channel: str
    zero_code_lsb: float                  # code at 0 degC
    sensitivity_lsb_per_degC: float
    source: str = "datasheet"


@dataclass(frozen=True)
class ChannelLimits:
    """What stays per channel: range and linearity, from the per-channel records."""

    channel: str
    unit: str
    range_min: float | None
    range_max: float | None
    nonlinearity_pct_fs: float | None
    asymmetry_pct: float | None
    from_run: str | None


@dataclass(frozen=True)
class Flag:
    """A finding for QA: two runs that disagree beyond their uncertainty, and by how much."""

    kind: str                             # "same-mounting" | "up-down-bias"
    channel: str
    runs: tuple[str, str]
    z: float                              # difference over its combined standard uncertainty
    message: str


@dataclass(frozen=True)
class ApplyNotes:
    direction: str = "raw -> physical"
    order: str = ("accelerometer a = (K M)^-1 (raw - b); each gyro triad w = (K M)^-1 "
                  "(raw - b - G a); magnetometer B = S (raw - h); temperature = (raw - "
                  "zero) / sensitivity")
    units: str = "g, deg/s, gauss, degC (app.contracts.channels.KIND_UNITS)"
    apply: str = "app.calibration.unit.apply_unit(unit_calibration, codes)"


@dataclass(frozen=True)
class UnitCalibration:
    device_serial: str
    device_model: str
    unit_id: int | None
    plan: str
    runs: tuple[RunRef, ...]
    reference_time: str                   # the end of the plan: the biases are at this time
    gyro: tuple[Triad, ...]               # one per range
    accelerometer: Triad
    magnetometer: Magnetometer
    temperature: Temperature
    channels: tuple[ChannelLimits, ...]
    flags: tuple[Flag, ...]
    table_time_s: float                   # the runs' own durations (samples' span)
    notes: ApplyNotes = field(default_factory=ApplyNotes)
    algorithm_version: str = ALGORITHM_VERSION
    format: str = FORMAT

    def triad(self, sensor: str) -> Triad:
        for triad in (*self.gyro, self.accelerometer):
            if triad.sensor == sensor:
                return triad
        raise KeyError(f"no triad {sensor!r}; expected one of "
                       f"{', '.join(t.sensor for t in (*self.gyro, self.accelerometer))}")

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = _ADAPTER.dump_python(self, mode="json")
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> UnitCalibration:
        """A record from its JSON form; ValueError saying what does not fit."""
        record: UnitCalibration = _ADAPTER.validate_python(data)
        return record


_ADAPTER = TypeAdapter(UnitCalibration)
