"""The run.json header as the server takes it from an agent (docs/run-directory.md, "run.json").

`RunHeader` is the published schema (docs/schemas/run_header.json): strict types (no text for a
number), no unknown field, channel kinds and units from the documented table
(app/contracts/channels.py, KIND_UNITS). `check_against_run` then checks what the header claims
against the run the server created: the serial, the station, the mount, the stimulus, the profile
and its planned step count. Once a run holds a header, a final header (run_finished) may differ
only in FINAL_FIELDS: what a run learns while it goes.
"""
from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from app.contracts.channels import KIND_UNITS
from app.contracts.orientation import Mount, OrientationError

OUTCOMES = ("completed", "aborted", "error")
# What the capture adds to run.json as the run goes and at its end (agent/capture.py).
FINAL_FIELDS = frozenset({"steps", "finished_at", "outcome", "reason", "stop_failed", "packets",
                          "unit_id", "first_sequence"})
MAX_HEADER_CHANNELS = 64
Sign = Literal[1, -1]
Name = Annotated[str, Field(min_length=1, max_length=64)]
Count = Annotated[int, Field(ge=0, le=2**31 - 1)]


class HeaderError(ValueError):
    """A header that does not follow the schema or contradicts its run; says what was expected."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class ChannelSpec(_Strict):
    name: Name
    kind: Literal["accelerometer", "gyroscope", "magnetometer", "temperature"]
    unit: str = Field(max_length=16)

    @model_validator(mode="after")
    def _unit_of_kind(self) -> ChannelSpec:
        if self.unit != KIND_UNITS[self.kind]:
            raise ValueError(f"channel {self.name!r}: a {self.kind} is in "
                             f"{KIND_UNITS[self.kind]!r}, not {self.unit!r}")
        return self


class StepEntry(_Strict):
    index: Count
    commanded_rate_dps: float = Field(allow_inf_nan=False)
    file: Name
    samples: Count | None = None
    stop_angle_deg: float | None = Field(None, allow_inf_nan=False)


class StepExtra(_Strict):
    """A step message's `extra`: the step's other run.json fields."""

    file: Name | None = None
    samples: Count | None = None
    stop_angle_deg: float | None = Field(None, allow_inf_nan=False)


class PacketCounts(_Strict):
    accepted: Count
    rejected: dict[str, Count] = Field(default_factory=dict, max_length=64)


class RunHeader(_Strict):
    """run.json: every field the capture writes; the first seven are required."""

    format: Literal["wimucal-run/1"]
    device_serial: str = Field(min_length=1, max_length=32)
    stimulus: Literal["rate", "centripetal", "azimuth", "static"]
    sample_rate_hz: float = Field(gt=0, le=100_000, allow_inf_nan=False)
    channels: list[ChannelSpec] = Field(min_length=1, max_length=MAX_HEADER_CHANNELS)
    orientation: str = Field(max_length=16)
    aligned_axis: Literal["x", "y", "z"]
    aligned_sign: Sign
    device_model: str | None = Field(None, max_length=64)
    radius_m: float | None = Field(None, gt=0, allow_inf_nan=False)
    centripetal_sign: Sign | None = None
    steps: list[StepEntry] = Field(default_factory=list, max_length=100_000)
    profile: str | None = Field(None, max_length=64)
    program: str | None = Field(None, max_length=64)
    steps_total: Count | None = None
    settle_s: float | None = Field(None, ge=0, allow_inf_nan=False)
    station: str | None = Field(None, max_length=64)
    operator: str | None = Field(None, max_length=128)
    run_id: str | None = Field(None, max_length=64)
    started_at: str | None = Field(None, max_length=40)
    finished_at: str | None = Field(None, max_length=40)
    outcome: Literal["completed", "aborted", "error"] | None = None
    reason: str | None = Field(None, max_length=2000)
    stop_failed: str | None = Field(None, max_length=2000)  # the table may still be turning
    packets: PacketCounts | None = None
    unit_id: Count | None = None
    first_sequence: Count | None = None
    software_version: str | None = Field(None, max_length=64)
    # The station's Type B uncertainty settings (app/calibration/budget.py); absent: defaults.
    radius_tolerance_m: float | None = Field(None, ge=0, allow_inf_nan=False)
    rate_accuracy_ppm: float | None = Field(None, ge=0, allow_inf_nan=False)
    alignment_deg: float | None = Field(None, ge=0, allow_inf_nan=False)

    @field_validator("orientation")
    @classmethod
    def _orientation(cls, value: str) -> str:
        try:
            Mount.parse(value)
        except OrientationError as exc:
            raise ValueError(str(exc)) from None
        return value

    @model_validator(mode="after")
    def _consistent(self) -> RunHeader:
        names = [c.name for c in self.channels]
        for name in names:
            if names.count(name) > 1 or name in ("t_s", "table_rate_dps"):
                raise ValueError(f"channel name {name!r} is used twice (t_s and "
                                 "table_rate_dps are the CSV's first columns)")
        if self.stimulus == "centripetal" and (self.radius_m is None
                                               or self.centripetal_sign is None):
            raise ValueError("a centripetal run needs radius_m > 0 and centripetal_sign")
        mount = Mount.parse(self.orientation)
        axis, sign = mount.aligned("centripetal" if self.stimulus == "centripetal" else "rate")
        if (self.aligned_axis, self.aligned_sign) != (axis, sign):
            raise ValueError(f"aligned_axis/aligned_sign {self.aligned_axis}/{self.aligned_sign}: "
                             f"orientation {self.orientation!r} on a {self.stimulus} run puts "
                             f"the stimulus on {axis}/{sign}")
        return self


def _describe(exc: ValidationError, limit: int = 3) -> str:
    errors = exc.errors()
    missing = [str(e["loc"][0]) for e in errors if e["type"] == "missing" and len(e["loc"]) == 1]
    if missing:
        return f"missing required field(s): {', '.join(missing)}"
    parts = []
    for error in errors[:limit]:
        where = ".".join(str(p) for p in error["loc"]) or "header"
        parts.append(f"{where}: {error['msg']}")
    more = len(exc.errors()) - limit
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def parse_header(header: Any) -> RunHeader:
    """The header validated against the schema; raises HeaderError saying what was expected."""
    try:
        return RunHeader.model_validate(header)
    except ValidationError as exc:
        raise HeaderError(f"run header: {_describe(exc)}") from None


def check_against_run(header: RunHeader, *, run_id: int, device_serial: str, station: str,
                      orientation: str, stimulus: str, profile: str,
                      planned_steps: int) -> None:
    """Raise HeaderError if the header contradicts the run the server created."""
    expected: list[tuple[str, Any, Any]] = [
        ("device_serial", header.device_serial, device_serial),
        ("stimulus", header.stimulus, stimulus),
        ("orientation", str(Mount.parse(header.orientation)), str(Mount.parse(orientation))),
    ]
    if header.station:
        expected.append(("station", header.station, station))
    if header.profile is not None:
        expected.append(("profile", header.profile, profile))
    if header.steps_total is not None:
        expected.append(("steps_total", header.steps_total, planned_steps))
    if header.run_id is not None:
        expected.append(("run_id", header.run_id, str(run_id)))
    for field, got, want in expected:
        if got != want:
            raise HeaderError(f"run header: {field} {got!r} contradicts run {run_id}, "
                              f"whose {field} is {want!r}")


def check_final(final: dict[str, Any], started: dict[str, Any]) -> None:
    """Raise HeaderError if a final header changes what the started header fixed."""
    for key in sorted((final.keys() | started.keys()) - FINAL_FIELDS):
        if final.get(key) != started.get(key):
            raise HeaderError(f"final run header: {key} {final.get(key)!r} differs from the "
                              f"run_started header's {started.get(key)!r}; only "
                              f"{', '.join(sorted(FINAL_FIELDS))} may change")
