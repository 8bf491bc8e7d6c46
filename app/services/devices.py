"""Devices (WIMUs) by serial number: one format, matched case-insensitively.

Other calibration tools file units by case-sensitive ids and then miss them; here a serial is
stripped and upper-cased before it is stored or looked up, so "wimu-07" and "WIMU-07" are one
unit.
"""
from __future__ import annotations

import re

from sqlalchemy import func, select
from sqlalchemy.orm import Session, selectinload

from app.models import Device, Run
from app.services import Invalid, NotFound

SERIAL_PATTERN = re.compile(r"^[A-Z0-9._-]{1,32}$")
SERIAL_EXPECTED = "1-32 characters of letters, digits, '.', '_' or '-' (case is ignored)"


def normalise_serial(serial: str) -> str:
    canonical = (serial or "").strip().upper()
    if not SERIAL_PATTERN.match(canonical):
        raise Invalid(f"device serial {serial!r}: expected {SERIAL_EXPECTED}")
    return canonical


def get_or_create_device(session: Session, serial: str) -> Device:
    canonical = normalise_serial(serial)
    device = session.scalar(select(Device).where(Device.serial == canonical))
    if device is None:
        device = Device(serial=canonical)
        session.add(device)
        session.flush()
    return device


def get_device(session: Session, serial: str) -> Device:
    canonical = normalise_serial(serial)
    device = session.scalar(select(Device).where(Device.serial == canonical))
    if device is None:
        raise NotFound(f"no device with serial {canonical!r} has been tested")
    return device


def search_devices(session: Session, query: str | None, limit: int,
                   offset: int) -> list[tuple[Device, int]]:
    """Devices whose serial contains `query` (any case), with their run counts, by serial."""
    run_count = (select(func.count(Run.id)).where(Run.device_id == Device.id)
                 .correlate(Device).scalar_subquery())
    statement = select(Device, run_count).order_by(Device.serial).limit(limit).offset(offset)
    if query:
        escaped = query.strip().upper().replace("\\", "\\\\").replace("%", "\\%") \
            .replace("_", "\\_")
        statement = statement.where(Device.serial.like(f"%{escaped}%", escape="\\"))
    return [(device, count) for device, count in session.execute(statement)]


def device_history(session: Session, serial: str) -> tuple[Device, list[Run]]:
    """The device and its runs, newest first (calibrations loaded with them)."""
    device = get_device(session, serial)
    runs = list(session.scalars(
        select(Run).where(Run.device_id == device.id)
        .options(selectinload(Run.calibrations), selectinload(Run.station))
        .order_by(Run.created_at.desc(), Run.id.desc())))
    return device, runs
