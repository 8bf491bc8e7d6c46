"""Audit events: who did what to which record, and when (append-only)."""
from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from app.models import AuditEvent


def record(session: Session, actor: str, action: str, subject: str,
           detail: dict[str, Any] | None = None) -> AuditEvent:
    """Append one event in the caller's transaction, so it commits with the change it records."""
    event = AuditEvent(actor=actor, action=action, subject=subject, detail=detail)
    session.add(event)
    return event
