"""Server-side browser sessions: a random cookie whose SHA-256 names a `user_sessions` row.

Server-side rather than signed cookies so a session can be ended before it expires: logout,
a disabled account or a changed password ends it at once (a signed cookie stays valid until
its expiry, whatever the server knows).
"""
from __future__ import annotations

import secrets
from datetime import timedelta

from fastapi import Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import User, UserSession, as_utc, utcnow
from app.services.stations import TOKEN_BYTES, hash_token
from app.settings import Settings

SESSION_COOKIE = "wimucal_session"


def start_session(session: Session, user: User, settings: Settings) -> str:
    """A new session for `user`; returns the cookie value (never stored)."""
    cookie = secrets.token_urlsafe(TOKEN_BYTES)
    session.add(UserSession(user_id=user.id, token_sha256=hash_token(cookie),
                            expires_at=utcnow() + timedelta(seconds=settings.session_max_age_s)))
    session.flush()
    return cookie


def resolve(session: Session, cookie: str) -> User | None:
    """The logged-in user, or None if the session is unknown, ended, expired or disabled."""
    row = session.scalar(select(UserSession).where(UserSession.token_sha256 == hash_token(cookie)))
    if row is None or row.revoked_at is not None or as_utc(row.expires_at) <= utcnow():
        return None
    return None if row.user.disabled else row.user


def end_session(session: Session, cookie: str) -> None:
    row = session.scalar(select(UserSession).where(UserSession.token_sha256 == hash_token(cookie)))
    if row is not None and row.revoked_at is None:
        row.revoked_at = utcnow()


def set_cookie(response: Response, cookie: str, settings: Settings) -> None:
    # HttpOnly: page scripts never need it (they send the CSRF token instead). SameSite=Lax:
    # other sites' forms and scripts do not carry it on POSTs. Secure: see Settings.
    response.set_cookie(SESSION_COOKIE, cookie, max_age=settings.session_max_age_s, path="/",
                        httponly=True, samesite="lax", secure=bool(settings.session_cookie_secure))


def clear_cookie(response: Response, settings: Settings) -> None:
    response.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="lax",
                           secure=bool(settings.session_cookie_secure))
