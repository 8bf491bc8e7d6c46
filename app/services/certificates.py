"""Calibration certificates: what one says, assembled from stored, immutable records.

A certificate is issued for an approved calibration only (Conflict otherwise; a rejected one
is withdrawn). Its number is stable: derived from the calibration's id, which never changes
and is never reused ("WC-000123"). It carries the unit and its model; every value with its
expanded uncertainty (services/uncertainty.py, k = 2); the environment (the unit's own
temperature sensor over the run, by its nominal transfer); the procedure (profile, stored
program and a digest of the step table it ran, the fitting method and algorithm, the agent's
software version); the station and the reference equipment the run recorded when it started,
with each one's certificate number and due date (services/equipment.py); the approver and the
date of approval.

The pieces (`Procedure`, `Environment`, `Reference`, `Approval`, `ChannelValues`) do not depend
on there being one channel: a channel certificate is a `Certificate` with one `ChannelValues`,
and a unit certificate (issue 11's unit calibration) is the same with one per channel and a
"WU-" number, rendered by a second template over the same partials.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.contracts.channels import nominal_temperature_degC
from app.models import Calibration, Run, Step
from app.services import Conflict, calibrations, equipment, uncertainty

CHANNEL_PREFIX = "WC"


def channel_number(calibration_id: int) -> str:
    return f"{CHANNEL_PREFIX}-{calibration_id:06d}"


@dataclass(frozen=True)
class Value:
    label: str
    value: float | None
    expanded: float | None     # U, k = COVERAGE_FACTOR; None: no uncertainty stated
    unit: str


@dataclass(frozen=True)
class ChannelValues:
    channel: str
    unit: str
    version: int
    limits_version: int
    values: list[Value]


@dataclass(frozen=True)
class Procedure:
    profile: str
    description: str
    stimulus: str
    program: str
    step_table_sha256: str     # first 16 hex digits: identifies the step table the run used
    steps: int
    orientation: str
    radius_m: float | None
    method: str
    algorithm_version: str
    software_version: str | None


@dataclass(frozen=True)
class Environment:
    temperature_mean_degC: float | None
    temperature_min_degC: float | None
    temperature_max_degC: float | None


@dataclass(frozen=True)
class Reference:
    kind: str
    identifier: str
    certificate_number: str | None
    calibrated_by: str | None
    calibrated_on: str | None
    due_on: str | None
    in_date: bool
    overridden_by: str | None
    override_reason: str | None


@dataclass(frozen=True)
class Approval:
    approver: str
    approved_at: datetime
    comment: str | None


@dataclass(frozen=True)
class Certificate:
    number: str
    title: str
    serial: str
    model: str | None
    run_id: int
    measured_at: datetime
    station: str
    operator: str | None
    procedure: Procedure
    environment: Environment
    references: list[Reference]      # empty: the station was outside the equipment register
    channels: list[ChannelValues]
    approval: Approval
    coverage_factor: float = uncertainty.COVERAGE_FACTOR


def _values(calibration: Calibration) -> list[Value]:
    record, unit = calibration.record, calibration.unit

    def value(label: str, quantity: str, figure: float | None, value_unit: str) -> Value:
        return Value(label, figure, uncertainty.expanded(record, quantity), value_unit)

    rows = [value("Zero offset", "zero_offset_lsb", record.zero_offset_lsb, "lsb"),
            value("Sensitivity", "sensitivity", record.sensitivity, f"lsb/({unit})"),
            Value("Linear range from", record.range_min, None, unit),
            Value("Linear range to", record.range_max, None, unit),
            Value("Nonlinearity", record.nonlinearity_pct_fs, None, "% FS"),
            value("Asymmetry S+/S−", "asymmetry_pct", record.asymmetry_pct, "%")]
    if record.bias is not None:
        rows.append(value("Bias at datasheet zero", "bias", record.bias.value, record.bias.unit))
    if record.gain_ratio_440_2000 is not None:
        rows.append(value("Gain ratio 440/2000", "gain_ratio_440_2000",
                          record.gain_ratio_440_2000.value, ""))
    return rows


def channel_values(calibration: Calibration) -> ChannelValues:
    return ChannelValues(calibration.channel, calibration.unit, calibration.version,
                         calibration.limits_version, _values(calibration))


def procedure(run: Run, calibration: Calibration) -> Procedure:
    snapshot = run.profile_snapshot
    digest = hashlib.sha256(json.dumps(snapshot["steps"], sort_keys=True).encode()).hexdigest()
    return Procedure(snapshot["name"], snapshot["description"], snapshot["stimulus"],
                     snapshot["program"], digest[:16], len(snapshot["steps"]), run.orientation,
                     run.radius_m, calibration.method, calibration.algorithm_version,
                     run.software_version)


def environment(session: Session, run_id: int) -> Environment:
    """The unit's temperature channel over the run's steps: sample-weighted mean, extremes."""
    summaries = [(s.n_samples, (s.summary.get("channels") or {}).get("temp"))
                 for s in session.scalars(select(Step).where(Step.run_id == run_id))]
    temps = [(n, t) for n, t in summaries if t and n and t.get("mean_lsb") is not None]
    if not temps:
        return Environment(None, None, None)
    mean_lsb = math.fsum(n * t["mean_lsb"] for n, t in temps) / sum(n for n, _ in temps)
    return Environment(nominal_temperature_degC(mean_lsb),
                       nominal_temperature_degC(min(t["min_lsb"] for _, t in temps)),
                       nominal_temperature_degC(max(t["max_lsb"] for _, t in temps)))


def references(session: Session, run_id: int) -> list[Reference]:
    result = []
    for ref in equipment.run_references(session, run_id):
        cal = ref.calibration
        result.append(Reference(
            equipment.KIND_LABELS[ref.equipment.kind], ref.equipment.identifier,
            cal.certificate_number if cal else None, cal.calibrated_by if cal else None,
            cal.calibrated_on.isoformat() if cal else None,
            cal.due_on.isoformat() if cal else None, ref.in_date, ref.overridden_by,
            ref.override_reason))
    return result


def approval(calibration: Calibration) -> Approval:
    """The approval in force; Conflict if the calibration is not approved now."""
    latest = calibration.reviews[-1] if calibration.reviews else None
    if latest is None or latest.state != "approved" or calibration.qa_state != "approved":
        state = "withdrawn (rejected)" if calibration.qa_state == "rejected" else "pending"
        raise Conflict(f"calibration {calibration.id} is {calibration.qa_state}: a "
                       f"certificate is issued only for an approved calibration ({state})")
    return Approval(latest.reviewer, latest.created_at, latest.comment)


def channel_certificate(session: Session, calibration_id: int) -> Certificate:
    """The certificate of one approved channel calibration; NotFound, Conflict."""
    calibration = calibrations.get_calibration(session, calibration_id)
    approved = approval(calibration)
    run = calibration.run
    return Certificate(
        number=channel_number(calibration.id),
        title=f"Calibration certificate · channel {calibration.channel}",
        serial=run.device.serial, model=run.device.model, run_id=run.id,
        measured_at=run.started_at or run.created_at, station=run.station.name,
        operator=run.operator, procedure=procedure(run, calibration),
        environment=environment(session, run.id), references=references(session, run.id),
        channels=[channel_values(calibration)], approval=approved)
