"""Recalibration intervals per device model, and when each unit falls due.

A unit's interval is its model's row, or the "*" row for a model without one (and for a unit
whose model is unknown). A unit falls due `interval_days` after the date its values in force
were measured: the calibration in force of each channel (services/calibrations.py) comes from
a run, and the oldest such run's date decides, since the unit needs recalibrating as soon as
any channel does. A unit with nothing approved is not "due": it was never calibrated, and the
list says so apart.
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import date, timedelta

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.models import Calibration, Device, RecalibrationInterval, Run, as_utc, utcnow
from app.services import Invalid, NotFound, audit, calibrations
from app.services.equipment import DUE_SOON, DUE_SOON_DAYS, IN_DATE, OVERDUE

ANY_MODEL = "*"
MAX_INTERVAL_DAYS = 3650


def list_intervals(session: Session) -> list[RecalibrationInterval]:
    return list(session.scalars(select(RecalibrationInterval)
                                .order_by(RecalibrationInterval.device_model)))


def interval_for(session: Session, model: str | None,
                 rows: list[RecalibrationInterval] | None = None
                 ) -> RecalibrationInterval | None:
    """The model's interval, else the "*" one; `rows` (list_intervals) saves the query."""
    by_model = {r.device_model: r for r in (list_intervals(session) if rows is None else rows)}
    return by_model.get(model or ANY_MODEL) or by_model.get(ANY_MODEL)


def set_interval(session: Session, model: str, interval_days: int,
                 actor: str) -> RecalibrationInterval:
    """Create or change one model's interval ("*": every model without its own); audited."""
    model = (model or "").strip()
    if not model or len(model) > 64:
        raise Invalid("device model: expected 1-64 characters, or * for every other model")
    if not 1 <= interval_days <= MAX_INTERVAL_DAYS:
        raise Invalid(f"interval {interval_days} days: expected 1 to {MAX_INTERVAL_DAYS}")
    row = session.scalar(select(RecalibrationInterval)
                         .where(RecalibrationInterval.device_model == model))
    before = row.interval_days if row is not None else None
    if row is None:
        row = RecalibrationInterval(device_model=model, interval_days=interval_days,
                                    updated_by=actor)
        session.add(row)
    row.interval_days, row.updated_by, row.updated_at = interval_days, actor, utcnow()
    session.flush()
    audit.record(session, actor, "interval-set", f"interval:{model}",
                 {"device_model": model, "before_days": before, "interval_days": interval_days})
    return row


def measured_on(run: Run) -> date:
    """The date a run measured the unit."""
    return as_utc(run.started_at or run.created_at).date()


@dataclass(frozen=True)
class UnitDue:
    device: Device
    calibrated_on: date
    interval_days: int | None
    due_on: date | None           # None: no interval applies
    days_left: int | None
    state: str                    # in date | due soon | overdue | no interval


def _due(device: Device, calibrated_on: date, interval: RecalibrationInterval | None,
         on: date) -> UnitDue:
    if interval is None:
        return UnitDue(device, calibrated_on, None, None, None, "no interval")
    due_on = calibrated_on + timedelta(days=interval.interval_days)
    days_left = (due_on - on).days
    state = OVERDUE if days_left < 0 else DUE_SOON if days_left <= DUE_SOON_DAYS else IN_DATE
    return UnitDue(device, calibrated_on, interval.interval_days, due_on, days_left, state)


def unit_due(session: Session, device: Device, in_force: list[Calibration],
             on: date) -> UnitDue:
    """When a unit with these calibrations in force falls due."""
    return _due(device, min(measured_on(c.run) for c in in_force),
                interval_for(session, device.model), on)


def due_for_device(session: Session, serial: str, on: date) -> UnitDue | None:
    """When the unit falls due; None if it has no approved calibration."""
    try:
        device, in_force = calibrations.current_for_device(session, serial)
    except NotFound:
        return None
    return unit_due(session, device, in_force, on)


def units_due(session: Session, on: date, within_days: int | None) -> list[UnitDue]:
    """Every calibrated unit falling due within `within_days` (None: all), soonest first.

    One query: per unit and channel the calibration in force is picked in SQL by the order
    services/calibrations.py `current_for_device` uses (approved, aligned, calibrating run;
    newest run by creation time, then id, then version), and the unit's date is its oldest
    in-force run's; tests/app/test_intervals.py checks both agree."""
    newest = func.row_number().over(
        partition_by=(Run.device_id, Calibration.channel),
        order_by=(Run.created_at.desc(), Run.id.desc(), Calibration.version.desc()))
    ranked = (select(Run.device_id.label("device_id"),
                     func.coalesce(Run.started_at, Run.created_at).label("measured_at"),
                     newest.label("rank"))
              .join(Calibration, Calibration.run_id == Run.id)
              .where(Run.kind.in_(calibrations.CALIBRATING_KINDS),
                     Calibration.role == "aligned", Calibration.qa_state == "approved")
              .subquery())
    rows = session.execute(select(ranked.c.device_id, func.min(ranked.c.measured_at))
                           .where(ranked.c.rank == 1).group_by(ranked.c.device_id)).all()
    devices = {d.id: d for d in session.scalars(
        select(Device).where(Device.id.in_([device_id for device_id, _ in rows])))}
    table = list_intervals(session)
    due = [_due(devices[device_id], as_utc(measured_at).date(),
                interval_for(session, devices[device_id].model, table), on)
           for device_id, measured_at in rows]
    if within_days is not None:
        due = [d for d in due if d.days_left is not None and d.days_left <= within_days]
    return sorted(due, key=lambda d: (d.days_left is None, d.days_left or 0,
                                      d.device.serial))
