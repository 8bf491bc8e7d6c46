"""Request and response bodies of the REST API, named by role (RunCreate, RunPublic, ...)."""
from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from app.models import as_utc

RunKind = Literal["calibration", "verification", "rerun"]
RunStatus = Literal["queued", "running", "completed", "aborted", "error"]
QaState = Literal["pending", "approved", "rejected"]


class OrmModel(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    @field_validator("*", mode="after")
    @classmethod
    def _aware_utc(cls, value: Any) -> Any:
        # SQLite hands stored times back naive; the schema promises RFC 3339 date-times,
        # which carry an offset.
        return as_utc(value) if isinstance(value, datetime) else value



class Message(BaseModel):
    """The body of every error: what went wrong and what was expected."""

    detail: str


class StationPublic(OrmModel):
    name: str
    revoked: bool
    created_at: datetime
    last_seen_at: datetime | None
    online: bool = Field(False, description="An agent is connected now.")


class ProfilePublic(OrmModel):
    name: str
    program: str = Field(description="The controller's stored program (`EXEC <program>`).")
    stimulus: str = Field(description="rate | centripetal | azimuth")
    needs_radius: bool
    description: str
    steps: list[dict[str, Any]] = Field(description="Nominal step table: commanded_rate_dps, "
                                        "dwell_s, stop_angle_deg (acctst: at the "
                                        "controller's power-up radius).")


class DevicePublic(OrmModel):
    serial: str = Field(description="Upper-case; looked up case-insensitively.")
    model: str | None
    created_at: datetime
    run_count: int = 0


class CalibrationPublic(OrmModel):
    id: int
    run_id: int
    channel: str
    unit: str
    role: str = Field(description="aligned (conversion values) or cross-axis")
    version: int
    method: str
    threshold: float | None
    algorithm_version: str
    sensitivity: float | None = Field(description="lsb per unit (g or deg/s)")
    sensitivity_stderr: float | None
    zero_offset_lsb: float | None
    zero_offset_stderr: float | None
    nonlinearity_pct_fs: float | None
    qa_state: QaState
    created_at: datetime
    created_by: str


class ReviewPublic(OrmModel):
    id: int
    calibration_id: int
    state: Literal["approved", "rejected"]
    reviewer: str
    comment: str | None
    created_at: datetime


class CalibrationDetail(CalibrationPublic):
    result: dict[str, Any] = Field(description="The engine's full record (to_dict()).")
    reviews: list[ReviewPublic]


class StepPublic(OrmModel):
    index: int
    commanded_rate_dps: float
    n_samples: int
    summary: dict[str, Any] = Field(description="duration_s, table_rate_mean_dps and per "
                                    "channel mean_lsb, std_lsb, min_lsb, max_lsb.")
    extra: dict[str, Any] | None
    created_at: datetime


class RunCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    station: str = Field(description="Name of the station (turntable PC) to run on.")
    device_serial: str = Field(description="1-32 of A-Z a-z 0-9 . _ -; case is ignored.")
    profile: str = Field(description="A profile name from GET /api/v1/profiles.")
    orientation: str = Field(description="'<up>[,<inward>]' unit axes, e.g. '+z' or '+z,+x'.")
    radius_m: float | None = Field(None, gt=0, description="Required by centripetal profiles.")
    kind: RunKind = "calibration"
    reference_override: str | None = Field(
        None, min_length=1, max_length=2000, description="Admins only: start although the "
        "station's reference equipment is out of date, for this reason (audited).")


class RunAbort(BaseModel):
    reason: str = Field("aborted through the API", max_length=2000)


class RunPublic(OrmModel):
    id: int
    device_serial: str
    station: str = Field(validation_alias="station_name")
    profile_name: str
    orientation: str
    radius_m: float | None
    operator: str | None
    kind: RunKind
    status: RunStatus
    reason: str | None
    abort_reason: str | None = Field(None, description="The operator's, if one aborted it.")
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    software_version: str | None
    packets_accepted: int | None
    packets_rejected: int | None


class RunAborting(RunPublic):
    leads_to: Literal["aborted"] = Field(
        "aborted", description="The status the abort leads to: `status` is still running "
        "(202) until the station confirms, already aborted (200) if it was offline.")


class RunDetail(RunPublic):
    profile_snapshot: dict[str, Any]
    header: dict[str, Any] | None
    steps: list[StepPublic]
    calibrations: list[CalibrationPublic]


class DeviceHistory(DevicePublic):
    runs: list[RunPublic] = Field(description="Newest first.")
    calibrations: list[CalibrationPublic] = Field(description="Of those runs, every version.")

    @classmethod
    def from_history(cls, device, runs) -> DeviceHistory:
        return cls(serial=device.serial, model=device.model, created_at=device.created_at,
                   run_count=len(runs), runs=[RunPublic.model_validate(r) for r in runs],
                   calibrations=[CalibrationPublic.model_validate(c)
                                 for r in runs for c in r.calibrations])


class Reanalyse(BaseModel):
    model_config = ConfigDict(extra="forbid")
    method: Literal["robust", "slope"] = "robust"
    threshold: float | None = Field(None, gt=0, description="The method's linearity "
                                    "threshold; the engine's default when omitted.")


class ReviewCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    state: Literal["approved", "rejected"]
    comment: str | None = Field(None, max_length=2000)


class ConversionValue(BaseModel):
    channel: str
    unit: str
    sensitivity: float | None = Field(description="lsb per unit")
    zero_offset_lsb: float | None
    sensitivity_stderr: float | None
    zero_offset_stderr: float | None
    calibration_id: int
    run_id: int
    version: int
    approved_at: datetime | None


class ChannelValues(BaseModel):
    device_serial: str
    model_direction: str = Field(
        "raw_to_physical: value_unit = (code_lsb - zero_offset_lsb) / sensitivity",
        description="How to apply the values (app/calibration apply()).")
    channels: list[ConversionValue]

    @classmethod
    def from_current(cls, device, calibrations) -> ChannelValues:
        def approved_at(calibration):
            times = [r.created_at for r in calibration.reviews if r.state == "approved"]
            return times[-1] if times else None
        return cls(device_serial=device.serial, channels=[ConversionValue(
            channel=c.channel, unit=c.unit, sensitivity=c.sensitivity,
            zero_offset_lsb=c.zero_offset_lsb, sensitivity_stderr=c.sensitivity_stderr,
            zero_offset_stderr=c.zero_offset_stderr, calibration_id=c.id, run_id=c.run_id,
            version=c.version, approved_at=approved_at(c)) for c in calibrations])


class UnitReviewPublic(OrmModel):
    id: int
    unit_calibration_id: int
    state: Literal["approved", "rejected"]
    reviewer: str
    comment: str | None
    created_at: datetime


class UnitCalibrationPublic(OrmModel):
    id: int
    device_serial: str
    version: int
    plan: str
    algorithm_version: str
    run_ids: list[int] = Field(description="The runs it was built from.")
    flag_count: int = Field(description="Findings for QA (record.flags).")
    qa_state: QaState
    created_at: datetime
    created_by: str

    @classmethod
    def of(cls, row) -> UnitCalibrationPublic:
        return cls.model_validate({**{k: getattr(row, k) for k in cls.model_fields
                                      if k != "device_serial"},
                                   "device_serial": row.device.serial})


class UnitCalibrationDetail(UnitCalibrationPublic):
    record: dict[str, Any] = Field(description="The unit model (app.contracts."
                                   "unit_calibration.UnitCalibration.to_dict()).")
    reviews: list[UnitReviewPublic]

    @classmethod
    def of(cls, row) -> UnitCalibrationDetail:
        public = UnitCalibrationPublic.of(row).model_dump()
        return cls(**public, record=row.record,
                   reviews=[UnitReviewPublic.model_validate(r) for r in row.reviews])


class PlanItemState(BaseModel):
    key: str
    need: str = Field(description="The item in words, e.g. '+y up on the 2000 range'.")
    state: Literal["missing", "captured", "approved"]
    stimulus: str
    orientation: str
    profiles: list[str] = Field(description="Runs of these profiles satisfy it; the first "
                                "is proposed.")
    radius_m: float | None
    calibrates: list[str]
    run_ids: list[int]


class Completeness(BaseModel):
    plan: str
    complete: bool
    missing: list[str] = Field(description="What is missing, in words.")
    next: PlanItemState | None = Field(description="The next mounting to run.")
    items: list[PlanItemState]

    @classmethod
    def of(cls, state) -> Completeness:
        items = [PlanItemState(key=i.item.key, need=i.item.need, state=i.state,
                               stimulus=i.item.stimulus, orientation=i.item.orientation,
                               profiles=list(i.item.profiles), radius_m=i.item.radius_m,
                               calibrates=list(i.item.calibrates), run_ids=list(i.run_ids))
                 for i in state.items]
        return cls(plan=state.plan.name, complete=state.complete,
                   missing=[i.need for i in state.missing],
                   next=next((i for i in items if i.state == "missing"), None), items=items)


class DeviceCalibration(BaseModel):
    device_serial: str
    at: datetime | None = Field(description="The time asked about (`?at=`), or none: now.")
    approved_at: datetime = Field(description="When QA approved the unit calibration in force.")
    unit_calibration: UnitCalibrationDetail
    completeness: Completeness
    apply: str = Field("app.calibration.unit.apply_unit(record, codes); docs/calibration.md",
                       description="How to turn raw codes into physical units with `record`.")


class ExportPage(BaseModel):
    records: list[dict[str, Any]] = Field(description="docs/export.md defines a record.")
    next_cursor: str = Field(description="Pass as `since` next time; unchanged when empty.")
