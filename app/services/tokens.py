"""Read-only API tokens for scripts (the export's puller): create, authenticate, revoke, list.

Like station tokens they are 256 random bits shown once and stored as a SHA-256
(services/stations.py); a revoked token stays listed, so the audit log's names still resolve.
"""
from __future__ import annotations

import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import TOKEN_SCOPES, ApiToken, utcnow
from app.services import Conflict, Invalid, NotFound
from app.services.stations import STATION_NAME, TOKEN_BYTES, hash_token

# Lets a leaked token be recognised as ours (secret scanners, logs) and told from a station's.
TOKEN_PREFIX = "wmc_"


def _new_plaintext() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(TOKEN_BYTES)


def create_token(session: Session, name: str, scope: str, created_by: str) -> tuple[ApiToken, str]:
    """A new token and its plaintext, which is returned once and never stored."""
    if not STATION_NAME.match(name or ""):
        raise Invalid(f"token name {name!r}: expected 1-64 characters of letters, digits, "
                      "'.', '_' or '-', starting with a letter or digit")
    if scope not in TOKEN_SCOPES:
        raise Invalid(f"token scope {scope!r}: expected one of {', '.join(TOKEN_SCOPES)}")
    if session.scalar(select(ApiToken).where(ApiToken.name == name)) is not None:
        raise Conflict(f"an API token named {name!r} already exists")
    plaintext = _new_plaintext()
    token = ApiToken(name=name, scope=scope, created_by=created_by,
                     token_sha256=hash_token(plaintext))
    session.add(token)
    session.flush()
    return token, plaintext


def reissue_token(session: Session, name: str) -> str:
    """A new plaintext for token `name`, active again; the old plaintext stops working."""
    token = get_token(session, name)
    plaintext = _new_plaintext()
    token.token_sha256, token.revoked_at = hash_token(plaintext), None
    return plaintext


def authenticate(session: Session, plaintext: str) -> ApiToken | None:
    """The token, or None if unknown or revoked."""
    token = session.scalar(select(ApiToken).where(ApiToken.token_sha256 == hash_token(plaintext)))
    return token if token is not None and token.revoked_at is None else None


def get_token(session: Session, name: str) -> ApiToken:
    token = session.scalar(select(ApiToken).where(ApiToken.name == name))
    if token is None:
        raise NotFound(f"no API token named {name!r}")
    return token


def revoke_token(session: Session, name: str) -> ApiToken:
    token = get_token(session, name)
    if token.revoked_at is None:
        token.revoked_at = utcnow()
    return token


def list_tokens(session: Session) -> list[ApiToken]:
    return list(session.scalars(select(ApiToken).order_by(ApiToken.name)))
