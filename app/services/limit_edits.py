"""Editing the acceptance limits: each save is a whole new version, checked and audited.

`check_rows` turns the submitted rows (strings, as a form sends them) into limit fields or
says, per row and field, what was expected; `save_version` stores the rows as version N + 1
with who, when and why, and one "limits-edit" audit event listing every row added, changed or
removed. Nothing is updated in place: the calibrations judged by an earlier version keep it.

A row is refused when: its sensor kind is unknown; its channel pattern matches no channel of
that kind (a typo would silently limit nothing); role, quantity or verification criterion is
not one of the known words; a bound is not a finite number, both are open, or low >= high;
the marginal band is negative or leaves nothing between the bands; a "tolerance" criterion has
no positive tolerance; or two rows have the same model, kind, channels, quantity and role.
"""
from __future__ import annotations

import math
from fnmatch import fnmatchcase
from typing import Any

from sqlalchemy.orm import Session

from app.contracts.channels import CHANNELS, KIND_UNITS
from app.models import LIMIT_ROLES, VERIFY_CRITERIA, AcceptanceLimit, LimitVersion
from app.services import Invalid, audit
from app.services.limits import QUANTITIES, current_version, load_version

FIELDS = ("device_model", "sensor_kind", "channel_glob", "role", "quantity", "low", "high",
          "units", "marginal_band", "verify_by", "verify_tolerance", "source")
KEY_FIELDS = ("device_model", "sensor_kind", "channel_glob", "quantity", "role")
Errors = dict[tuple[int, str], str]


class LimitsInvalid(Invalid):
    """Some rows are wrong; `errors` maps (row index, field) to what was expected."""

    def __init__(self, errors: Errors) -> None:
        first = next(iter(errors.items()))
        super().__init__(f"{len(errors)} field(s) need correcting; row {first[0][0] + 1} "
                         f"{first[0][1]}: {first[1]}")
        self.errors = errors


def _number(text: str, *, required: bool) -> float | None:
    text = (text or "").strip().replace(",", ".")
    if not text:
        if required:
            raise ValueError("expected a number")
        return None
    value = float(text)
    if not math.isfinite(value):
        raise ValueError("expected a finite number")
    return value


def _check_row(raw: dict[str, str]) -> tuple[dict[str, Any], dict[str, str]]:
    row: dict[str, Any] = {name: (raw.get(name) or "").strip() for name in FIELDS}
    errors: dict[str, str] = {}
    row["device_model"] = row["device_model"] or "*"
    if len(row["device_model"]) > 64:
        errors["device_model"] = "expected at most 64 characters (* for every model)"
    if row["sensor_kind"] not in KIND_UNITS:
        errors["sensor_kind"] = f"expected one of {', '.join(KIND_UNITS)}"
    elif not row["channel_glob"] or len(row["channel_glob"]) > 32 or not any(
            kind == row["sensor_kind"] and fnmatchcase(name, row["channel_glob"])
            for name, kind, _unit in CHANNELS):
        errors["channel_glob"] = (f"expected a pattern matching at least one "
                                  f"{row['sensor_kind']} channel, e.g. * or gyro_*_440")
    for name, allowed in (("role", LIMIT_ROLES), ("quantity", QUANTITIES),
                          ("verify_by", VERIFY_CRITERIA)):
        if row[name] not in allowed:
            errors[name] = f"expected one of {', '.join(allowed)}"
    for name, required in (("low", False), ("high", False), ("marginal_band", True),
                           ("verify_tolerance", False)):
        try:
            row[name] = _number(raw.get(name, ""), required=required)
        except ValueError as exc:
            errors[name] = f"{exc}" if "expected" in str(exc) else "expected a number"
            row[name] = None
    low, high, band = row["low"], row["high"], row["marginal_band"]
    if "low" not in errors and "high" not in errors:
        if low is None and high is None:
            errors["high"] = "expected at least one bound (leave the other open)"
        elif low is not None and high is not None and low >= high:
            errors["high"] = f"expected more than the low bound {low:g}"
    if band is not None and "marginal_band" not in errors:
        if band < 0:
            errors["marginal_band"] = "expected 0 or more"
        elif low is not None and high is not None and low < high and 2 * band >= high - low:
            errors["marginal_band"] = f"expected less than half the span ({(high - low) / 2:g})"
    if row["verify_by"] == "tolerance" and "verify_tolerance" not in errors and \
            not (row["verify_tolerance"] or 0) > 0:
        errors["verify_tolerance"] = "expected a positive tolerance for the tolerance criterion"
    if not row["units"] or len(row["units"]) > 24:
        errors["units"] = "expected 1-24 characters, e.g. lsb/(deg/s)"
    row["source"] = row["source"] or None
    return row, errors


def check_rows(rows: list[dict[str, str]]) -> list[dict[str, Any]]:
    """The rows as limit fields; raises LimitsInvalid saying what each wrong field expects."""
    errors: Errors = {}
    checked: list[dict[str, Any]] = []
    seen: dict[tuple[Any, ...], int] = {}
    for index, raw in enumerate(rows):
        row, row_errors = _check_row(raw)
        errors.update({(index, name): message for name, message in row_errors.items()})
        key = tuple(row[k] for k in KEY_FIELDS)
        if key in seen and not row_errors:
            errors[(index, "channel_glob")] = (f"row {seen[key] + 1} already limits this "
                                               "model, sensor, channels, quantity and role")
        seen.setdefault(key, index)
        checked.append(row)
    if errors:
        raise LimitsInvalid(errors)
    return checked


def _row_key(row: dict[str, Any]) -> str:
    return " / ".join(str(row[k]) for k in KEY_FIELDS)


def _as_fields(limit: AcceptanceLimit) -> dict[str, Any]:
    return {name: getattr(limit, name) for name in FIELDS}


def save_version(session: Session, rows: list[dict[str, str]], comment: str,
                 actor: str) -> LimitVersion:
    """Check `rows` and store them as the next version; Invalid if nothing changed."""
    comment = (comment or "").strip()
    checked = check_rows(rows)
    if not comment:
        raise Invalid("comment: expected why the limits change (it is kept with the version)")
    current = current_version(session)
    before = {_row_key(f): f for f in map(_as_fields, load_version(session, current).limits)}
    after = {_row_key(row): row for row in checked}
    changes = [{"row": key, "before": before.get(key), "after": after.get(key)}
               for key in sorted(before.keys() | after.keys())
               if before.get(key) != after.get(key)]
    if not changes:
        raise Invalid(f"nothing changed: the rows are those of version {current}")
    version = LimitVersion(version=current + 1, created_by=actor, comment=comment)
    session.add(version)
    session.flush()
    for row in checked:
        session.add(AcceptanceLimit(version=version.version, **row))
    session.flush()
    audit.record(session, actor, "limits-edit", f"limits:v{version.version}",
                 {"version": version.version, "previous_version": current,
                  "comment": comment, "changes": changes})
    return version
