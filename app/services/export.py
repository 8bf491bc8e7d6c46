"""The production export: calibration review events in commit order, behind an opaque cursor.

Two feeds with the same cursor rules: per-channel calibrations (`page`) and unit calibrations
(`unit_page`: one QA decision on one unit's whole model, carrying the record).

A record is one QA decision (approved or rejected) on one calibration, carrying that
calibration's values (docs/export.md), the limits version it was judged by, its certificate
number (approvals only) and when a unit calibrated by it falls due (services/intervals.py).
Records are ordered by the review event's id; review events are serialised
(services/calibrations.py) so ids commit in increasing order, and a cursor "after id N"
therefore never skips or repeats a record.
"""
from __future__ import annotations

import base64
import binascii
from datetime import timedelta
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import (
    Calibration,
    CalibrationReview,
    Device,
    RecalibrationInterval,
    Run,
    Station,
    UnitCalibration,
    UnitCalibrationReview,
)
from app.services import Invalid, audit, certificates, intervals, uncertainty

CURSOR_PREFIX = "review:"
UNIT_CURSOR_PREFIX = "unit-review:"
MAX_PAGE = 1000
# Columns of a record, in CSV order (docs/export.md describes each).
FIELDS = ("record_id", "event", "reviewed_at", "reviewer", "comment", "calibration_id",
          "device_serial", "device_model", "channel", "unit", "role", "version", "method",
          "threshold", "algorithm_version", "sensitivity", "sensitivity_stderr", "zero_offset_lsb",
          "zero_offset_stderr", "sensitivity_combined_standard", "sensitivity_expanded_k2",
          "sensitivity_from_radius", "zero_offset_expanded_k2", "fit_flags",
          "bias_walk_lsb_per_rts", "temperature_mean_degC", "temperature_min_degC",
          "temperature_max_degC", "range_min", "range_max", "nonlinearity_pct_fs",
          "asymmetry_pct", "calibrated_at", "run_id", "run_kind", "run_created_at",
          "station", "profile", "orientation", "radius_m", "limits_version",
          "certificate_number", "recalibration_interval_days", "recalibration_due_on")


def encode_cursor(review_id: int, prefix: str = CURSOR_PREFIX) -> str:
    return base64.urlsafe_b64encode(f"{prefix}{review_id}".encode()).decode().rstrip("=")


def decode_cursor(cursor: str | None, prefix: str = CURSOR_PREFIX) -> int:
    """The review id a cursor points after; 0 for the start. Raises Invalid on a bad cursor."""
    if not cursor:
        return 0
    try:
        text = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)).decode()
        if text.startswith(prefix) and text[len(prefix):].isdigit():
            return int(text[len(prefix):])
    except (binascii.Error, UnicodeDecodeError, ValueError):
        pass
    raise Invalid(f"cursor {cursor!r}: expected a next_cursor value returned by this export, "
                  "or no cursor to start from the beginning")


def _due(session: Session, table: list[RecalibrationInterval], run: Run,
         device: Device) -> tuple[int | None, str | None]:
    interval = intervals.interval_for(session, device.model, table)
    if interval is None:
        return None, None
    due_on = intervals.measured_on(run) + timedelta(days=interval.interval_days)
    return interval.interval_days, due_on.isoformat()


def _record(session: Session, table: list[RecalibrationInterval], review: CalibrationReview,
            calibration: Calibration, run: Run, device: Device,
            station: Station) -> dict[str, Any]:
    record = calibration.record
    interval_days, due_on = _due(session, table, run, device)
    return {
        "record_id": review.id, "event": review.state,
        "reviewed_at": review.created_at.isoformat(), "reviewer": review.reviewer,
        "comment": review.comment, "calibration_id": calibration.id,
        "device_serial": device.serial, "device_model": device.model,
        "channel": calibration.channel, "unit": calibration.unit,
        "role": calibration.role,
        "version": calibration.version, "method": calibration.method,
        "threshold": calibration.threshold, "algorithm_version": calibration.algorithm_version,
        "sensitivity": calibration.sensitivity,
        "sensitivity_stderr": calibration.sensitivity_stderr,
        "zero_offset_lsb": calibration.zero_offset_lsb,
        "zero_offset_stderr": calibration.zero_offset_stderr,
        "sensitivity_combined_standard": uncertainty.standard(record, "sensitivity"),
        "sensitivity_expanded_k2": uncertainty.expanded(record, "sensitivity"),
        "sensitivity_from_radius": record.radius.sensitivity_stderr_from_radius
        if record.radius else None,
        "zero_offset_expanded_k2": uncertainty.expanded(record, "zero_offset_lsb"),
        # Never a silent pass: a poor fit's flag travels with the values.
        "fit_flags": "; ".join(record.flags) or None,
        "bias_walk_lsb_per_rts": record.drift.walk_lsb_per_rts if record.drift else None,
        "temperature_mean_degC": record.temperature.mean_degC if record.temperature else None,
        "temperature_min_degC": record.temperature.min_degC if record.temperature else None,
        "temperature_max_degC": record.temperature.max_degC if record.temperature else None,
        "range_min": record.range_min, "range_max": record.range_max,
        "nonlinearity_pct_fs": calibration.nonlinearity_pct_fs,
        "asymmetry_pct": record.asymmetry_pct,
        "calibrated_at": calibration.created_at.isoformat(), "run_id": run.id,
        "run_kind": run.kind, "run_created_at": run.created_at.isoformat(),
        "station": station.name, "profile": run.profile_name,
        "orientation": run.orientation, "radius_m": run.radius_m,
        "limits_version": calibration.limits_version,
        "certificate_number": certificates.channel_number(calibration.id)
        if review.state == "approved" else None,
        "recalibration_interval_days": interval_days, "recalibration_due_on": due_on,
    }


def page(session: Session, since: str | None, limit: int,
         actor: str = "export") -> tuple[list[dict[str, Any]], str]:
    """Records after `since`, oldest first, and the cursor to pass next time.

    With no new records the returned cursor equals the one given (or the start cursor), so a
    puller can always store it.
    """
    if not 1 <= limit <= MAX_PAGE:
        raise Invalid(f"limit {limit}: expected 1 to {MAX_PAGE}")
    after_id = decode_cursor(since)
    rows = session.execute(
        select(CalibrationReview, Calibration, Run, Device, Station)
        .join(Calibration, Calibration.id == CalibrationReview.calibration_id)
        .join(Run, Run.id == Calibration.run_id)
        .join(Device, Device.id == Run.device_id)
        .join(Station, Station.id == Run.station_id)
        .where(CalibrationReview.id > after_id)
        .order_by(CalibrationReview.id).limit(limit)).all()
    table = intervals.list_intervals(session)
    records = [_record(session, table, *row) for row in rows]
    next_cursor = encode_cursor(records[-1]["record_id"] if records else after_id)
    audit.record(session, actor, "export", "export:calibrations",
                 {"since": since, "count": len(records), "next_cursor": next_cursor})
    return records, next_cursor


def _unit_record(review: UnitCalibrationReview, row: UnitCalibration,
                 device: Device) -> dict[str, Any]:
    return {"record_id": review.id, "event": review.state,
            "reviewed_at": review.created_at.isoformat(), "reviewer": review.reviewer,
            "comment": review.comment, "unit_calibration_id": row.id,
            "device_serial": device.serial, "device_model": device.model,
            "version": row.version, "plan": row.plan,
            "algorithm_version": row.algorithm_version, "run_ids": row.run_ids,
            "flag_count": row.flag_count, "calibrated_at": row.created_at.isoformat(),
            "calibration": row.record}


def unit_page(session: Session, since: str | None, limit: int,
              actor: str = "export") -> tuple[list[dict[str, Any]], str]:
    """Unit calibration decisions after `since`, oldest first, and the next cursor."""
    if not 1 <= limit <= MAX_PAGE:
        raise Invalid(f"limit {limit}: expected 1 to {MAX_PAGE}")
    after_id = decode_cursor(since, UNIT_CURSOR_PREFIX)
    rows = session.execute(
        select(UnitCalibrationReview, UnitCalibration, Device)
        .join(UnitCalibration, UnitCalibration.id == UnitCalibrationReview.unit_calibration_id)
        .join(Device, Device.id == UnitCalibration.device_id)
        .where(UnitCalibrationReview.id > after_id)
        .order_by(UnitCalibrationReview.id).limit(limit)).all()
    records = [_unit_record(*row) for row in rows]
    next_cursor = encode_cursor(records[-1]["record_id"] if records else after_id,
                                UNIT_CURSOR_PREFIX)
    audit.record(session, actor, "export", "export:unit-calibrations",
                 {"since": since, "count": len(records), "next_cursor": next_cursor})
    return records, next_cursor
