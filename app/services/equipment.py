"""The equipment register: each station's reference equipment and its calibration certificates.

A station holds at most one piece of each kind in service (EQUIPMENT_KINDS: its turntable,
and the radius gauge that sets a centripetal run's mounting radius); registering another
retires the one before, which stays on record for the runs that used it. Certificates are
appended, never edited; the one in force is the newest by calibration date, and it is in date
up to and including its due date.

Before a run starts, `references_for_run` says what the run would be made with: every kind
its profile needs (a turntable always, a radius gauge when the profile needs a radius) must be
registered with a certificate in date, or the run is refused with the reasons. A station with
no equipment registered at all is outside the register: its runs go ahead, recorded as made
with no traceable reference, and the dashboard and certificates say so. An admin may override
a refusal with a reason; the override is audited and stays on the run's references.
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, date, datetime, timedelta

from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from app.models import (
    EQUIPMENT_KINDS,
    Equipment,
    EquipmentCalibration,
    Run,
    RunReference,
    Station,
    utcnow,
)
from app.services import Conflict, Invalid, NotFound, audit, stations

KIND_LABELS = {"turntable": "turntable", "radius_gauge": "radius gauge"}
MAX_INTERVAL_DAYS = 3650
DUE_SOON_DAYS = 30
IN_DATE, DUE_SOON, OVERDUE, NO_CERTIFICATE = "in date", "due soon", "overdue", "no certificate"


def today() -> date:
    return datetime.now(UTC).date()


def _text(value: str, name: str, max_chars: int) -> str:
    cleaned = (value or "").strip()
    if not cleaned or len(cleaned) > max_chars:
        raise Invalid(f"{name}: expected 1-{max_chars} characters")
    return cleaned


def register(session: Session, station_name: str, kind: str, identifier: str,
             actor: str) -> Equipment:
    """Put a piece of equipment in service on a station, retiring the one of its kind."""
    station = stations.get_station(session, station_name)
    if kind not in EQUIPMENT_KINDS:
        raise Invalid(f"equipment kind {kind!r}: expected one of {', '.join(EQUIPMENT_KINDS)}")
    identifier = _text(identifier, "identifier (make, model and serial or asset tag)", 64)
    for old in in_service(session, station.id):
        if old.kind == kind:
            old.retired_at = utcnow()
            audit.record(session, actor, "equipment-retire", f"equipment:{old.id}",
                         {"station": station.name, "kind": kind, "identifier": old.identifier,
                          "replaced_by": identifier})
    equipment = Equipment(station_id=station.id, kind=kind, identifier=identifier,
                          created_by=actor)
    session.add(equipment)
    session.flush()
    audit.record(session, actor, "equipment-add", f"equipment:{equipment.id}",
                 {"station": station.name, "kind": kind, "identifier": identifier})
    return equipment


def get_equipment(session: Session, equipment_id: int) -> Equipment:
    equipment = session.get(Equipment, equipment_id)
    if equipment is None:
        raise NotFound(f"no equipment with id {equipment_id}")
    return equipment


def record_calibration(session: Session, equipment_id: int, *, certificate_number: str,
                       calibrated_by: str, calibrated_on: date, interval_days: int,
                       actor: str) -> EquipmentCalibration:
    """Append a calibration certificate of the equipment; due = calibrated_on + interval."""
    equipment = get_equipment(session, equipment_id)
    if equipment.retired_at is not None:
        raise Conflict(f"equipment {equipment_id} ({equipment.identifier}) is retired")
    number = _text(certificate_number, "certificate number", 64)
    laboratory = _text(calibrated_by, "calibrated by (the laboratory that issued it)", 128)
    if calibrated_on > today():
        raise Invalid(f"calibrated on {calibrated_on}: expected a date no later than today")
    if not 1 <= interval_days <= MAX_INTERVAL_DAYS:
        raise Invalid(f"interval {interval_days} days: expected 1 to {MAX_INTERVAL_DAYS}")
    calibration = EquipmentCalibration(
        equipment_id=equipment.id, certificate_number=number, calibrated_by=laboratory,
        calibrated_on=calibrated_on, interval_days=interval_days,
        due_on=calibrated_on + timedelta(days=interval_days), recorded_by=actor)
    session.add(calibration)
    session.flush()
    audit.record(session, actor, "equipment-calibration", f"equipment:{equipment.id}",
                 {"certificate_number": number, "calibrated_by": laboratory,
                  "calibrated_on": calibrated_on.isoformat(), "interval_days": interval_days,
                  "due_on": calibration.due_on.isoformat()})
    return calibration


def in_service(session: Session, station_id: int | None = None) -> list[Equipment]:
    statement = select(Equipment).where(Equipment.retired_at.is_(None)) \
        .options(selectinload(Equipment.calibrations), selectinload(Equipment.station)) \
        .order_by(Equipment.station_id, Equipment.kind)
    if station_id is not None:
        statement = statement.where(Equipment.station_id == station_id)
    return list(session.scalars(statement))


@dataclass(frozen=True)
class EquipmentStatus:
    equipment: Equipment
    calibration: EquipmentCalibration | None    # the certificate in force
    state: str                                  # in date | due soon | overdue | no certificate
    days_left: int | None                       # to the due date; negative once overdue

    @property
    def label(self) -> str:
        return f"{KIND_LABELS[self.equipment.kind]} {self.equipment.identifier}"


def status(equipment: Equipment, on: date) -> EquipmentStatus:
    calibration = max(equipment.calibrations, key=lambda c: (c.calibrated_on, c.id),
                      default=None)
    if calibration is None:
        return EquipmentStatus(equipment, None, NO_CERTIFICATE, None)
    days_left = (calibration.due_on - on).days
    state = OVERDUE if days_left < 0 else DUE_SOON if days_left <= DUE_SOON_DAYS else IN_DATE
    return EquipmentStatus(equipment, calibration, state, days_left)


def register_view(session: Session, on: date) -> list[EquipmentStatus]:
    return [status(e, on) for e in in_service(session)]


def falling_due(session: Session, on: date, within_days: int = DUE_SOON_DAYS
                ) -> list[EquipmentStatus]:
    """Equipment without a certificate, overdue, or due within `within_days`, soonest first."""
    pending = [s for s in register_view(session, on)
               if s.days_left is None or s.days_left <= within_days]
    return sorted(pending, key=lambda s: (s.days_left is not None, s.days_left or 0))


def stations_outside_register(session: Session) -> list[Station]:
    registered = {e.station_id for e in in_service(session)}
    return [s for s in stations.list_stations(session)
            if not s.revoked and s.id not in registered]


def required_kinds(needs_radius: bool) -> tuple[str, ...]:
    return ("turntable", "radius_gauge") if needs_radius else ("turntable",)


@dataclass(frozen=True)
class ReferenceCheck:
    statuses: list[EquipmentStatus]    # what the run would be made with
    problems: list[str]                # why it may not start (empty: it may)


def check(session: Session, station: Station, needs_radius: bool,
          on: date | None = None) -> ReferenceCheck:
    """The station's references for a run needing these kinds, and what is wrong with them."""
    on = on or today()
    held = {e.kind: status(e, on) for e in in_service(session, station.id)}
    if not held:
        return ReferenceCheck([], [])
    problems = []
    for kind in required_kinds(needs_radius):
        current = held.get(kind)
        if current is None:
            problems.append(f"station {station.name} has no {KIND_LABELS[kind]} in the "
                            "equipment register")
        elif current.calibration is None:
            problems.append(f"{current.label} has no calibration certificate on record")
        elif current.state == OVERDUE:
            problems.append(f"{current.label}: certificate "
                            f"{current.calibration.certificate_number} fell due on "
                            f"{current.calibration.due_on.isoformat()}")
    statuses = [held[k] for k in required_kinds(needs_radius) if k in held]
    return ReferenceCheck(statuses, problems)


def refusal(station: Station, problems: list[str]) -> str:
    return (f"station {station.name}'s reference equipment is not in date: "
            f"{'; '.join(problems)}. Recalibrate it and record the certificate on the "
            "equipment page, or an admin may override with a reason.")


def attach_references(session: Session, run: Run, needs_radius: bool, *, actor: str,
                      override_reason: str | None) -> None:
    """Record the run's reference equipment, or raise Conflict with the reasons it may not
    start; `override_reason` (an admin's, checked by the caller) lets it start anyway."""
    result = check(session, run.station, needs_radius)
    reason = (override_reason or "").strip() or None
    if result.problems and reason is None:
        raise Conflict(refusal(run.station, result.problems))
    for item in result.statuses:
        in_date = item.state in (IN_DATE, DUE_SOON)
        session.add(RunReference(
            run_id=run.id, equipment_id=item.equipment.id,
            equipment_calibration_id=item.calibration.id if item.calibration else None,
            in_date=in_date, overridden_by=None if in_date else actor,
            override_reason=None if in_date else reason))
    if result.problems:
        audit.record(session, actor, "reference-override", f"run:{run.id}",
                     {"station": run.station.name, "problems": result.problems,
                      "reason": reason})
    session.flush()


def run_references(session: Session, run_id: int) -> list[RunReference]:
    return list(session.scalars(
        select(RunReference).where(RunReference.run_id == run_id)
        .options(selectinload(RunReference.equipment), selectinload(RunReference.calibration))
        .order_by(RunReference.id)))
