"""The acceptance-limits page: the current version as an editable table (QA and admins), any
earlier version read-only, and the history of versions.

The form posts every row as `row-<i>-<field>` (with `row-<i>-delete` to drop it), `rows` (how
many), and a comment. Blank rows (the spare ones at the bottom) are ignored. Refused rows come
back with each message beside its field, keyed by the row's place in the form.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.contracts.channels import KIND_UNITS
from app.models import LIMIT_ROLES, VERIFY_CRITERIA, AcceptanceLimit, LimitVersion
from app.services import NotFound
from app.services.limit_edits import FIELDS, LimitsInvalid
from app.services.limits import QUANTITIES, current_version, load_version

SPARE_ROWS = 2
MAX_ROWS = 500


def _text(value: object) -> str:
    # repr: the shortest text that reads back as the same float, so a save changes nothing.
    if value is None:
        return ""
    return repr(value) if isinstance(value, float) else str(value)


def row_texts(limit: AcceptanceLimit) -> dict[str, str]:
    return {name: _text(getattr(limit, name)) for name in FIELDS}


@dataclass
class LimitsPage:
    version: LimitVersion
    current: int
    rows: list[dict[str, str]]                     # as shown (and posted back)
    errors: dict[tuple[int, str], str] = field(default_factory=dict)
    comment: str = ""
    message: str | None = None
    history: list[LimitVersion] = field(default_factory=list)
    choices: dict[str, tuple[str, ...]] = field(default_factory=lambda: {
        "sensor_kind": tuple(KIND_UNITS), "role": LIMIT_ROLES, "quantity": QUANTITIES,
        "verify_by": VERIFY_CRITERIA})

    @property
    def editable(self) -> bool:
        return self.version.version == self.current


def _history(session: Session) -> list[LimitVersion]:
    return list(session.scalars(select(LimitVersion).order_by(LimitVersion.version.desc())))


def limits_page(session: Session, version: int | None = None) -> LimitsPage:
    current = current_version(session)
    shown = session.get(LimitVersion, version or current)
    if shown is None:
        raise NotFound(f"no limits version {version}; the current one is {current}")
    rows = [row_texts(limit) for limit in load_version(session, shown.version).limits]
    if shown.version == current:
        rows += [{name: "" for name in FIELDS} for _ in range(SPARE_ROWS)]
    return LimitsPage(shown, current, rows, history=_history(session))


def submitted_rows(form: Mapping[str, str]) -> tuple[list[dict[str, str]], list[int]]:
    """The rows to save and, for each, its place in the form (for the error messages)."""
    try:
        count = min(max(int(form.get("rows", "0")), 0), MAX_ROWS)
    except ValueError:
        count = 0
    rows, places = [], []
    for index in range(count):
        raw = {name: str(form.get(f"row-{index}-{name}", "")) for name in FIELDS}
        if form.get(f"row-{index}-delete") or not any(v.strip() for v in raw.values()):
            continue
        rows.append(raw)
        places.append(index)
    return rows, places


def refused_page(session: Session, form: Mapping[str, str], error: Exception) -> LimitsPage:
    """The submitted form again, with the messages beside the fields they concern."""
    page = limits_page(session)
    try:
        count = min(max(int(form.get("rows", "0")), 0), MAX_ROWS)
    except ValueError:
        count = 0
    page.rows = [{name: str(form.get(f"row-{i}-{name}", "")) for name in FIELDS}
                 | {"delete": "on" if form.get(f"row-{i}-delete") else ""}
                 for i in range(count)]
    _rows, places = submitted_rows(form)
    if isinstance(error, LimitsInvalid):
        page.errors = {(places[i], name): message for (i, name), message in error.errors.items()}
    page.message = getattr(error, "message", str(error))
    page.comment = str(form.get("comment", ""))
    return page
