"""Revoking a station or an API token, recorded in the audit log under the admin's name.

One place for both the admin JSON API (app/routes/admin.py) and the admin page.
"""
from __future__ import annotations

from sqlalchemy.orm import Session

from app.models import ApiToken, Station
from app.services import audit, stations, tokens


def revoke_station(session: Session, actor: str, name: str) -> Station:
    station = stations.revoke_station(session, name)
    audit.record(session, actor, "station-revoke", f"station:{station.name}")
    return station


def revoke_token(session: Session, actor: str, name: str) -> ApiToken:
    token = tokens.revoke_token(session, name)
    audit.record(session, actor, "token-revoke", f"token:{token.name}")
    return token
