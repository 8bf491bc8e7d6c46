"""Stations (one per turntable PC) and their tokens: create, authenticate, revoke, list."""
from __future__ import annotations

import hashlib
import re
import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Station, utcnow
from app.services import Conflict, Invalid, NotFound

STATION_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
TOKEN_BYTES = 32  # 256 bits: a plain SHA-256 of the token is then safe to store
# A configured token must be as hard to guess as a generated one is (~190 bits of base64).
MIN_PROVISIONED_TOKEN_CHARS = 32


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def create_station(session: Session, name: str) -> tuple[Station, str]:
    """A new station and its token; the plaintext is returned once and never stored."""
    if not STATION_NAME.match(name or ""):
        raise Invalid(f"station name {name!r}: expected 1-64 characters of letters, digits, "
                      "'.', '_' or '-', starting with a letter or digit")
    if session.scalar(select(Station).where(Station.name == name)) is not None:
        raise Conflict(f"a station named {name!r} already exists")
    token = secrets.token_urlsafe(TOKEN_BYTES)
    station = Station(name=name, token_sha256=hash_token(token), revoked=False)
    session.add(station)
    session.flush()
    return station, token


def provision(session: Session, name: str, token: str) -> Station:
    """Make station `name` exist with this token (from site configuration); revives it."""
    if len(token) < MIN_PROVISIONED_TOKEN_CHARS:
        raise Invalid(f"token for station {name!r}: expected at least "
                      f"{MIN_PROVISIONED_TOKEN_CHARS} random characters")
    station = session.scalar(select(Station).where(Station.name == name))
    if station is None:
        station, _ = create_station(session, name)
    station.token_sha256, station.revoked = hash_token(token), False
    return station


def authenticate(session: Session, token: str) -> Station | None:
    """The station holding this token, or None if unknown or revoked; notes when it was seen."""
    station = session.scalar(select(Station).where(Station.token_sha256 == hash_token(token)))
    if station is None or station.revoked:
        return None
    station.last_seen_at = utcnow()
    return station


def get_station(session: Session, name: str) -> Station:
    station = session.scalar(select(Station).where(Station.name == name))
    if station is None:
        raise NotFound(f"no station named {name!r}")
    return station


def revoke_station(session: Session, name: str) -> Station:
    station = get_station(session, name)
    station.revoked = True
    return station


def list_stations(session: Session) -> list[Station]:
    return list(session.scalars(select(Station).order_by(Station.name)))
