"""Revoking a station or an API token, recorded in the audit log under the admin's name.

One place for both the admin JSON API (app/routes/admin.py) and the admin page. A revoked
station's agent is dropped once the revocation has committed (`disconnect_station`), so a
reconnect in between cannot authenticate with the token again.
"""
from __future__ import annotations

import anyio.from_thread
from sqlalchemy.orm import Session

from app.models import ApiToken, Station
from app.services import audit, stations, tokens
from app.services.station_hub import StationHub


def revoke_station(session: Session, actor: str, name: str) -> Station:
    station = stations.revoke_station(session, name)
    audit.record(session, actor, "station-revoke", f"station:{station.name}")
    return station


def disconnect_station(hub: StationHub, name: str) -> None:
    """End the station's live connection (4001 "station revoked"); from a sync route's worker
    thread, after the commit."""
    anyio.from_thread.run(hub.drop_station, name)


def revoke_token(session: Session, actor: str, name: str) -> ApiToken:
    token = tokens.revoke_token(session, name)
    audit.record(session, actor, "token-revoke", f"token:{token.name}")
    return token
