"""SQLAlchemy 2 models: stations, devices, profiles, runs, steps, calibrations, unit
calibrations, audit events, users with their browser sessions, read-only API tokens, and
acceptance limits; the quality system's reference equipment, recalibration intervals and
verification results.

The schema itself is created only by the Alembic migrations in migrations/. Raw samples live in
`step_samples`, apart from the per-step summary people query ("raw data are attachments, not
measurements"). Calibrations are never updated except for the `qa_state` cache of their latest
review event; the review events are the history.

Over 300 lines on purpose: the whole schema in one module, in the migrations' order, so a
reviewer checks a migration against one file and every relationship resolves without imports
between model modules.
"""
from __future__ import annotations

from datetime import UTC, date, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from app.contracts.calibration import ChannelCalibration
from app.contracts.unit_calibration import UnitCalibration as UnitRecord

RUN_KINDS = ("calibration", "verification", "rerun")
# "incomplete": the station said completed, but fewer steps were stored than planned.
RUN_STATUSES = ("queued", "running", "completed", "incomplete", "aborted", "error")
RUN_FINISHED = ("completed", "incomplete", "aborted", "error")
QA_STATES = ("pending", "approved", "rejected")
ROLES = ("operator", "qa", "admin")
TOKEN_SCOPES = ("export",)
# An acceptance limit's channels: only the one on the stimulus axis, or any (also cross-axis).
LIMIT_ROLES = ("aligned", "any")
# How a verification run judges a quantity against the calibration in force
# (app/services/verification.py): within the combined expanded uncertainty, or a tolerance.
VERIFY_CRITERIA = ("uncertainty", "tolerance")
# Reference equipment a station holds (app/services/equipment.py).
EQUIPMENT_KINDS = ("turntable", "radius_gauge")


def utcnow() -> datetime:
    return datetime.now(UTC)


def as_utc(moment: datetime) -> datetime:
    """A stored time as aware UTC: SQLite hands timezone-aware columns back naive."""
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


class UtcDateTime(TypeDecorator[datetime]):
    """A timezone-aware column that reads back aware UTC on every database: SQLite hands
    `DateTime(timezone=True)` back naive, and every timestamp we show or export (approved_at,
    reviewed_at, ...) is ISO 8601 with its offset."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        return as_utc(value) if value is not None else None


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, datetime: UtcDateTime()}


class Station(Base):
    __tablename__ = "stations"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    # Tokens are 256-bit random strings, so a plain SHA-256 cannot be brute-forced.
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    revoked: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    last_seen_at: Mapped[datetime | None]


class Device(Base):
    __tablename__ = "devices"
    id: Mapped[int] = mapped_column(primary_key=True)
    # Stored upper-case: serials are matched case-insensitively (services/devices.py).
    serial: Mapped[str] = mapped_column(String(32), unique=True)
    model: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    runs: Mapped[list[Run]] = relationship(back_populates="device", order_by="Run.id")


class Profile(Base):
    __tablename__ = "profiles"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    program: Mapped[str] = mapped_column(String(64))
    stimulus: Mapped[str] = mapped_column(String(16))
    needs_radius: Mapped[bool] = mapped_column(Boolean)
    description: Mapped[str] = mapped_column(Text)
    steps: Mapped[list[dict[str, Any]]] = mapped_column(JSON)  # nominal step table


class Run(Base):
    __tablename__ = "runs"
    __table_args__ = (Index("ix_runs_device_created", "device_id", "created_at"),
                      Index("ix_runs_station_status", "station_id", "status"))
    id: Mapped[int] = mapped_column(primary_key=True)
    device_id: Mapped[int] = mapped_column(ForeignKey("devices.id"))
    station_id: Mapped[int] = mapped_column(ForeignKey("stations.id"))
    profile_name: Mapped[str] = mapped_column(String(64))
    profile_snapshot: Mapped[dict[str, Any]]  # the profile and step table this run executes
    orientation: Mapped[str] = mapped_column(String(16))
    radius_m: Mapped[float | None] = mapped_column(Float)
    operator: Mapped[str | None] = mapped_column(String(128))
    kind: Mapped[str] = mapped_column(String(16), default="calibration")
    status: Mapped[str] = mapped_column(String(16), default="queued")
    reason: Mapped[str | None] = mapped_column(Text)
    abort_reason: Mapped[str | None] = mapped_column(Text)  # the operator's, when one aborted
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    software_version: Mapped[str | None] = mapped_column(String(64))
    header: Mapped[dict[str, Any] | None]  # run.json as the agent sent it
    packets_accepted: Mapped[int | None] = mapped_column(Integer)
    packets_rejected: Mapped[int | None] = mapped_column(Integer)
    device: Mapped[Device] = relationship(back_populates="runs")
    station: Mapped[Station] = relationship()
    steps: Mapped[list[Step]] = relationship(back_populates="run", order_by="Step.index")
    calibrations: Mapped[list[Calibration]] = relationship(
        back_populates="run", order_by="(Calibration.channel, Calibration.version)")

    @property
    def device_serial(self) -> str:
        return self.device.serial

    @property
    def station_name(self) -> str:
        return self.station.name


class Step(Base):
    __tablename__ = "steps"
    __table_args__ = (UniqueConstraint("run_id", "index", name="uq_steps_run_index"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"))
    index: Mapped[int] = mapped_column(Integer)
    commanded_rate_dps: Mapped[float] = mapped_column(Float)
    n_samples: Mapped[int] = mapped_column(Integer)
    summary: Mapped[dict[str, Any]]  # per channel: mean_lsb, std_lsb, min/max codes
    extra: Mapped[dict[str, Any] | None]
    content_sha256: Mapped[str] = mapped_column(String(64))  # makes re-sends comparable
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    run: Mapped[Run] = relationship(back_populates="steps")
    # Set when the step is stored, so the step and its samples are inserted together (a group
    # of steps in one INSERT each); never loaded through here (services/runs.step_samples).
    samples_row: Mapped[StepSamples] = relationship(cascade="all, delete-orphan", lazy="raise")


class StepSamples(Base):
    """The raw samples of one step, compressed; loaded only for analysis and downloads."""

    __tablename__ = "step_samples"
    step_id: Mapped[int] = mapped_column(ForeignKey("steps.id"), primary_key=True)
    encoding: Mapped[str] = mapped_column(String(16))  # "npz/1": services/samples.py
    data: Mapped[bytes] = mapped_column(LargeBinary)


class Calibration(Base):
    __tablename__ = "calibrations"
    __table_args__ = (UniqueConstraint("run_id", "channel", "version",
                                       name="uq_calibrations_run_channel_version"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), index=True)
    channel: Mapped[str] = mapped_column(String(32))
    version: Mapped[int] = mapped_column(Integer)
    method: Mapped[str] = mapped_column(String(16))
    threshold: Mapped[float | None] = mapped_column(Float)
    algorithm_version: Mapped[str] = mapped_column(String(32))
    unit: Mapped[str] = mapped_column(String(16))
    # "aligned": the sensing axis was on the stimulus, so these are conversion values;
    # "cross-axis": a perpendicular axis, whose slope is cross-axis sensitivity.
    role: Mapped[str] = mapped_column(String(16))
    sensitivity: Mapped[float | None] = mapped_column(Float)  # lsb per unit
    sensitivity_stderr: Mapped[float | None] = mapped_column(Float)
    zero_offset_lsb: Mapped[float | None] = mapped_column(Float)
    zero_offset_stderr: Mapped[float | None] = mapped_column(Float)
    nonlinearity_pct_fs: Mapped[float | None] = mapped_column(Float)
    result: Mapped[dict[str, Any]]  # the full record's JSON form (ChannelCalibration.to_dict())
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    created_by: Mapped[str] = mapped_column(String(128))
    qa_state: Mapped[str] = mapped_column(String(16), default="pending")
    # The acceptance-limits version this calibration was judged by (app/services/limits.py).
    limits_version: Mapped[int] = mapped_column(ForeignKey("limit_versions.version"),
                                                default=1)
    run: Mapped[Run] = relationship(back_populates="calibrations")
    reviews: Mapped[list[CalibrationReview]] = relationship(
        back_populates="calibration", order_by="CalibrationReview.id")

    @property
    def record(self) -> ChannelCalibration:
        """The engine's full record, typed (app.contracts.calibration)."""
        return ChannelCalibration.from_dict(self.result)


class CalibrationReview(Base):
    """One QA decision; its id orders the production export (services/export.py)."""

    __tablename__ = "calibration_reviews"
    id: Mapped[int] = mapped_column(primary_key=True)
    calibration_id: Mapped[int] = mapped_column(ForeignKey("calibrations.id"), index=True)
    state: Mapped[str] = mapped_column(String(16))
    reviewer: Mapped[str] = mapped_column(String(128))
    comment: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    calibration: Mapped[Calibration] = relationship(back_populates="reviews")


class UnitCalibration(Base):
    """One model of a whole unit from the runs of its plan (app.contracts.unit_calibration);
    immutable and versioned per device, reviewed by QA as a whole."""

    __tablename__ = "unit_calibrations"
    __table_args__ = (UniqueConstraint("device_id", "version",
                                       name="uq_unit_calibrations_device_version"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    device_id: Mapped[int] = mapped_column(ForeignKey("devices.id"))
    version: Mapped[int] = mapped_column(Integer)
    plan: Mapped[str] = mapped_column(String(64))
    algorithm_version: Mapped[str] = mapped_column(String(32))
    run_ids: Mapped[list[int]] = mapped_column(JSON)
    flag_count: Mapped[int] = mapped_column(Integer)
    record: Mapped[dict[str, Any]] = mapped_column(JSON)  # UnitCalibration.to_dict()
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    created_by: Mapped[str] = mapped_column(String(128))
    qa_state: Mapped[str] = mapped_column(String(16), default="pending")
    device: Mapped[Device] = relationship()
    reviews: Mapped[list[UnitCalibrationReview]] = relationship(
        back_populates="unit_calibration", order_by="UnitCalibrationReview.id")

    @property
    def model(self) -> UnitRecord:
        return UnitRecord.from_dict(self.record)


class UnitCalibrationReview(Base):
    __tablename__ = "unit_calibration_reviews"
    id: Mapped[int] = mapped_column(primary_key=True)
    unit_calibration_id: Mapped[int] = mapped_column(ForeignKey("unit_calibrations.id"),
                                                     index=True)
    state: Mapped[str] = mapped_column(String(16))
    reviewer: Mapped[str] = mapped_column(String(128))
    comment: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    unit_calibration: Mapped[UnitCalibration] = relationship(back_populates="reviews")


class AuditEvent(Base):
    __tablename__ = "audit_events"
    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime] = mapped_column(default=utcnow, index=True)
    actor: Mapped[str] = mapped_column(String(128))
    action: Mapped[str] = mapped_column(String(32))  # start, abort, reanalyse, review, export
    subject: Mapped[str] = mapped_column(String(128))  # e.g. "run:12", "user:ann"
    detail: Mapped[dict[str, Any] | None]


class User(Base):
    """A person who logs in; `role` is one of ROLES (app/auth/access.py says what each may do)."""

    __tablename__ = "users"
    id: Mapped[int] = mapped_column(primary_key=True)
    # Stored lower-case: usernames are matched case-insensitively (services/users.py).
    username: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(256))  # argon2id, PHC string format
    role: Mapped[str] = mapped_column(String(16))
    disabled: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    # Consecutive failed logins and the lockout they caused (services/users.py).
    failed_logins: Mapped[int] = mapped_column(Integer, default=0)
    locked_until: Mapped[datetime | None]


class UserSession(Base):
    """One browser login, server-side so logout, a disabled user or an admin can end it."""

    __tablename__ = "user_sessions"
    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id"), index=True)
    # The cookie carries 256 random bits; only their SHA-256 is stored, like station tokens.
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime]
    revoked_at: Mapped[datetime | None]
    user: Mapped[User] = relationship()


class ApiToken(Base):
    """A read-only bearer token for scripts (the production export's puller)."""

    __tablename__ = "api_tokens"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    scope: Mapped[str] = mapped_column(String(16))  # one of TOKEN_SCOPES
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    created_by: Mapped[str] = mapped_column(String(128))
    revoked_at: Mapped[datetime | None]


class LimitVersion(Base):
    """One version of the acceptance limits: every edit adds one (app/services/limit_edits.py);
    version 1 is the seed of migration 0002."""

    __tablename__ = "limit_versions"
    version: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    created_by: Mapped[str] = mapped_column(String(128))
    comment: Mapped[str] = mapped_column(Text)


class AcceptanceLimit(Base):
    """One acceptance limit of one limits version, as data (app/services/limits.py judges
    values against it); the table and its seed rows come from migrations 0002 and 0004."""

    __tablename__ = "acceptance_limits"
    __table_args__ = (UniqueConstraint("version", "device_model", "sensor_kind", "channel_glob",
                                       "quantity", "role",
                                       name="uq_acceptance_limits_version_row"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    version: Mapped[int] = mapped_column(ForeignKey("limit_versions.version"), index=True,
                                         default=1)
    device_model: Mapped[str] = mapped_column(String(64), default="*")  # fnmatch on Device.model
    sensor_kind: Mapped[str] = mapped_column(String(32))  # agent.devices.interfaces kinds
    channel_glob: Mapped[str] = mapped_column(String(32), default="*")
    role: Mapped[str] = mapped_column(String(16), default=LIMIT_ROLES[0])  # one of LIMIT_ROLES
    quantity: Mapped[str] = mapped_column(String(32))
    low: Mapped[float | None] = mapped_column(Float)
    high: Mapped[float | None] = mapped_column(Float)
    units: Mapped[str] = mapped_column(String(24))
    marginal_band: Mapped[float] = mapped_column(Float, default=0.0)  # same units as low/high
    source: Mapped[str | None] = mapped_column(Text)  # where the figures come from
    verify_by: Mapped[str] = mapped_column(String(16), default=VERIFY_CRITERIA[0])
    verify_tolerance: Mapped[float | None] = mapped_column(Float)  # same units as low/high


class Equipment(Base):
    """A station's reference equipment (its turntable, its radius gauge); retired, never
    deleted, so the runs that used it keep naming it."""

    __tablename__ = "equipment"
    id: Mapped[int] = mapped_column(primary_key=True)
    station_id: Mapped[int] = mapped_column(ForeignKey("stations.id"), index=True)
    kind: Mapped[str] = mapped_column(String(16))  # one of EQUIPMENT_KINDS
    identifier: Mapped[str] = mapped_column(String(64))  # make, model and serial or asset tag
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    created_by: Mapped[str] = mapped_column(String(128))
    retired_at: Mapped[datetime | None]
    station: Mapped[Station] = relationship()
    calibrations: Mapped[list[EquipmentCalibration]] = relationship(
        back_populates="equipment",
        order_by="(EquipmentCalibration.calibrated_on, EquipmentCalibration.id)")


class EquipmentCalibration(Base):
    """One calibration certificate of a piece of reference equipment; appended, never edited."""

    __tablename__ = "equipment_calibrations"
    id: Mapped[int] = mapped_column(primary_key=True)
    equipment_id: Mapped[int] = mapped_column(ForeignKey("equipment.id"), index=True)
    certificate_number: Mapped[str] = mapped_column(String(64))
    calibrated_by: Mapped[str] = mapped_column(String(128))  # the laboratory that issued it
    calibrated_on: Mapped[date]
    interval_days: Mapped[int] = mapped_column(Integer)
    due_on: Mapped[date]  # calibrated_on + interval_days
    recorded_at: Mapped[datetime] = mapped_column(default=utcnow)
    recorded_by: Mapped[str] = mapped_column(String(128))
    equipment: Mapped[Equipment] = relationship(back_populates="calibrations")


class RunReference(Base):
    """The reference equipment a run was made with, and its calibration then in force."""

    __tablename__ = "run_references"
    __table_args__ = (UniqueConstraint("run_id", "equipment_id", name="uq_run_references"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), index=True)
    equipment_id: Mapped[int] = mapped_column(ForeignKey("equipment.id"))
    # None: the equipment had no calibration on record (only an admin override allows that).
    equipment_calibration_id: Mapped[int | None] = mapped_column(
        ForeignKey("equipment_calibrations.id"))
    in_date: Mapped[bool] = mapped_column(Boolean)
    overridden_by: Mapped[str | None] = mapped_column(String(128))
    override_reason: Mapped[str | None] = mapped_column(Text)
    equipment: Mapped[Equipment] = relationship()
    calibration: Mapped[EquipmentCalibration | None] = relationship()


class RecalibrationInterval(Base):
    """How long a unit of a device model stays calibrated; "*" is every other model."""

    __tablename__ = "recalibration_intervals"
    id: Mapped[int] = mapped_column(primary_key=True)
    device_model: Mapped[str] = mapped_column(String(64), unique=True)
    interval_days: Mapped[int] = mapped_column(Integer)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_by: Mapped[str] = mapped_column(String(128))


class VerificationResult(Base):
    """One quantity of one channel of a verification run, against the calibration in force
    (app/services/verification.py); one row per fresh calibration version and quantity."""

    __tablename__ = "verification_results"
    __table_args__ = (UniqueConstraint("calibration_id", "quantity",
                                       name="uq_verification_results"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), index=True)
    calibration_id: Mapped[int] = mapped_column(ForeignKey("calibrations.id"))  # the fresh fit
    # The calibration in force it was compared with; None: the unit had none approved.
    reference_calibration_id: Mapped[int | None] = mapped_column(ForeignKey("calibrations.id"))
    channel: Mapped[str] = mapped_column(String(32))
    quantity: Mapped[str] = mapped_column(String(32))
    criterion: Mapped[str] = mapped_column(String(16))  # one of VERIFY_CRITERIA
    measured: Mapped[float | None] = mapped_column(Float)
    reference: Mapped[float | None] = mapped_column(Float)
    allowed: Mapped[float | None] = mapped_column(Float)  # the bound on |measured - reference|
    outcome: Mapped[str] = mapped_column(String(16))  # pass | fail | none (nothing to compare)
    limits_version: Mapped[int] = mapped_column(ForeignKey("limit_versions.version"))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    @property
    def difference(self) -> float | None:
        if self.measured is None or self.reference is None:
            return None
        return self.measured - self.reference
