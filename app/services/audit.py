"""Audit events: who did what to which record, and when (append-only)."""
from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import AuditEvent

# Every action the server records (docs/security.md), for filters that offer a choice.
ACTIONS = ("start", "abort", "reanalyse", "review", "export", "login", "login-refused",
           "logout", "user-add", "user-update", "token-create", "token-revoke", "station-add",
           "station-revoke", "station-report", "equipment-add", "equipment-retire",
           "equipment-calibration", "reference-override", "limits-edit", "interval-set")


def record(session: Session, actor: str, action: str, subject: str,
           detail: dict[str, Any] | None = None) -> AuditEvent:
    """Append one event in the caller's transaction, so it commits with the change it records."""
    event = AuditEvent(actor=actor, action=action, subject=subject, detail=detail)
    session.add(event)
    return event


def list_events(session: Session, *, action: str | None = None, actor: str | None = None,
                subject: str | None = None, since: datetime | None = None,
                before_id: int | None = None, limit: int = 100) -> list[AuditEvent]:
    """Events matching every filter given, newest first; `before_id` pages back."""
    statement = select(AuditEvent)
    for column, value in ((AuditEvent.action, action), (AuditEvent.actor, actor),
                          (AuditEvent.subject, subject)):
        if value is not None:
            statement = statement.where(column == value)
    if since is not None:
        statement = statement.where(AuditEvent.at >= since)
    if before_id is not None:
        statement = statement.where(AuditEvent.id < before_id)
    return list(session.scalars(statement.order_by(AuditEvent.id.desc()).limit(limit)))
