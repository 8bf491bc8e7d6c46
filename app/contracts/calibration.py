"""The calibration of one channel by one run: a typed, versioned, immutable record.

The engine (app.calibration) produces it; the server stores `to_dict()` as JSON beside the
queryable columns, and reads it back with `from_dict()`; pages, the export and `apply()` use
its attributes. The record never holds NaN or infinity: the engine gives None where a figure
does not exist (a step too short for a spread, a channel with no own range), so the JSON form
round-trips exactly. `FORMAT` names the record's layout: a record read back without one is of
the first layout; layout 2 adds, as defaulted fields, the drift model's figures (`drift`), the
temperature during the run (`temperature`), the GUM uncertainty budgets (`budgets`) and QA
flags (`flags`). `from_dict` reads both; a layout it does not know is refused.

The conversion it carries (`model`): physical = (code - zero_offset_lsb) / sensitivity, about
the sensor's own positive axis, in `unit`, valid from range_min to range_max
(app.calibration.apply; docs/calibration.md for reimplementing it in firmware).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import TypeAdapter

Format = Literal["wimucal-channel-calibration/1", "wimucal-channel-calibration/2"]
FORMATS: tuple[Format, ...] = ("wimucal-channel-calibration/1", "wimucal-channel-calibration/2")
FORMAT: Format = FORMATS[-1]
# A channel's role in its run: its sensing axis was on the stimulus (conversion values), or it
# was perpendicular (its slope is the cross-axis sensitivity).
Role = Literal["aligned", "cross-axis"]
ALIGNED: Role = "aligned"
CROSS_AXIS: Role = "cross-axis"


@dataclass(frozen=True)
class Estimate:
    """A value and its standard uncertainty (one standard error)."""

    value: float
    stderr: float


@dataclass(frozen=True)
class StepResult:
    """One step of the run as the fit saw it."""

    index: int
    stimulus: float                # x, in the channel's input unit along its positive axis
    stimulus_source: str           # "commanded" (the controller confirmed it) or "measured"
    mean_lsb: float | None         # None: no sample survived
    std_lsb: float | None          # None: fewer than two samples
    stderr_lsb: float | None
    n: int
    glitches: int                  # samples screened out as spikes (counted, never silent)
    saturated: bool
    residual_lsb: float | None     # step mean minus the fitted line
    used: bool                     # inside the linear range, so in the fit
    excluded_reason: str | None


@dataclass(frozen=True)
class ExcludedStep:
    index: int
    reason: str


@dataclass(frozen=True)
class Bias:
    """The zero-input error, in input units, of a unit read with the datasheet's zero code."""

    value: float
    stderr: float
    unit: str
    relative_to_lsb: float
    meaning: str = "zero-input reading, in input units, of the datasheet zero code"


@dataclass(frozen=True)
class Noise:
    """Allan-deviation noise of the zero-stimulus dwell (IEEE 952 conventions)."""

    convention: str
    dwell_s: float
    random_walk: float
    random_walk_unit: str
    random_walk_tau_s: float
    bias_instability: float
    bias_instability_unit: str
    bias_instability_tau_s: float
    bias_instability_bounded_by_dwell: bool
    allan_tau_s: tuple[float, ...]
    allan_deviation: tuple[float, ...]
    angle_random_walk_deg_per_sqrt_h: float | None = None   # gyros only
    bias_instability_deg_per_h: float | None = None         # gyros only


@dataclass(frozen=True)
class RadiusShare:
    """What the mounting radius's tolerance adds to a centripetal run's sensitivity error."""

    radius_m: float
    radius_tolerance_m: float
    sensitivity_stderr_from_radius: float
    sensitivity_stderr_total: float
    radius_share_of_variance: float


@dataclass(frozen=True)
class CrossAxis:
    """A cross-axis channel's slope as a share of its family's aligned channel's, in %."""

    value: float
    stderr: float
    reference_channel: str


@dataclass(frozen=True)
class GainRatio:
    """The 440 deg/s output's sensitivity over the 2000 deg/s output's, same axis."""

    value: float
    stderr: float
    channels: tuple[str, str]


@dataclass(frozen=True)
class Drift:
    """The bias as the fit followed it (app/calibration/walk.py): a random walk (REML) plus,
    where the temperature channel moved enough, a temperature coefficient and the bias
    referred to 25 degC."""

    walk_lsb_per_rts: float
    birge_ratio: float | None           # sqrt(chi2/dof); standard errors scaled by max(1, it)
    tempco_lsb_per_degC: Estimate | None = None
    offset_25c_lsb: Estimate | None = None
    model: str = "bias random walk (REML) and GLS over step means and zero-rate windows"


@dataclass(frozen=True)
class Temperature:
    """The temperature channel over the run's steps, by the datasheet line (docs/hardware.md)."""

    mean_degC: float
    min_degC: float
    max_degC: float


@dataclass(frozen=True)
class BudgetComponent:
    """One line of a GUM budget: a standard uncertainty of the quantity, in its unit."""

    source: str
    type: Literal["A", "B"]
    standard_uncertainty: float
    basis: str                          # where it comes from (fit, station setting, ...)


@dataclass(frozen=True)
class Budget:
    """A quantity's uncertainty budget: components, combined (root sum of squares) and
    expanded with coverage factor k."""

    quantity: str                       # a record field: sensitivity, zero_offset_lsb, ...
    unit: str
    components: tuple[BudgetComponent, ...]
    combined_standard: float
    coverage_factor: float
    expanded: float


@dataclass(frozen=True)
class Model:
    """How to apply the values: the direction and the formula, for a reader of the JSON."""

    direction: str = "raw -> physical"
    formula: str = "physical = (code - zero_offset_lsb) / sensitivity"
    apply: str = "app.calibration.apply(calibration, codes)"


@dataclass(frozen=True)
class ChannelCalibration:
    channel: str
    unit: str
    kind: str
    stimulus: str
    role: Role
    method: str
    threshold: float | None
    zero_offset_lsb: float
    zero_offset_stderr: float
    sensitivity: float                      # lsb per input unit
    sensitivity_stderr: float
    offset_sensitivity_covariance: float
    range_min: float
    range_max: float
    nonlinearity_pct_fs: float | None
    nonlinearity_rms_pct_fs: float | None
    asymmetry_pct: float | None
    asymmetry_stderr: float | None
    chi2: float
    dof: int
    n_steps_used: int
    steps_excluded: tuple[ExcludedStep, ...]
    steps: tuple[StepResult, ...]
    bias: Bias | None
    noise: Noise | None
    radius: RadiusShare | None
    sample_rate_hz: float
    range_from_channel: str | None = None   # the channel whose linear range was borrowed
    cross_axis_pct: CrossAxis | None = None
    gain_ratio_440_2000: GainRatio | None = None
    model: Model = field(default_factory=Model)
    drift: Drift | None = None
    temperature: Temperature | None = None
    budgets: tuple[Budget, ...] = ()
    flags: tuple[str, ...] = ()             # for QA: a poor fit, never a silent pass
    algorithm_version: str = "wimucal-cal/1"
    format: Format = FORMAT

    @property
    def sensitivity_unit(self) -> str:
        return f"lsb/({self.unit})"

    @property
    def sensitivity_estimate(self) -> Estimate:
        return Estimate(self.sensitivity, self.sensitivity_stderr)

    def budget(self, quantity: str) -> Budget | None:
        return next((b for b in self.budgets if b.quantity == quantity), None)

    def replace(self, **changes: Any) -> ChannelCalibration:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form stored with the calibration and served by the API."""
        data: dict[str, Any] = _ADAPTER.dump_python(self, mode="json")
        data["sensitivity_unit"] = self.sensitivity_unit
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ChannelCalibration:
        """A record from its JSON form (layout 1 or 2); ValueError saying what does not fit."""
        layout = data.get("format", FORMAT) if isinstance(data, dict) else None
        if layout not in FORMATS:
            raise ValueError(f"calibration record format {layout!r}: expected one of "
                             f"{', '.join(FORMATS)}")
        record: ChannelCalibration = _ADAPTER.validate_python(data)
        return record


_ADAPTER = TypeAdapter(ChannelCalibration)
