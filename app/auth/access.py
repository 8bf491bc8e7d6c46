"""Who is asking and what they may do: a logged-in user (session cookie) or an API token.

Roles: an operator starts and aborts runs; qa reviews, approves and re-analyses; admin manages
users, stations and tokens and may do everything the others may. API tokens only read.
Refusals say what was expected: 401 (with WWW-Authenticate) when nobody is logged in, 403
naming the role needed or the missing CSRF token.
"""
from __future__ import annotations

from dataclasses import dataclass

import anyio.to_thread
from fastapi import HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials
from sqlalchemy.orm import Session

from app.auth import csrf, sessions
from app.models import ApiToken, User
from app.services import tokens
from app.settings import Settings

# RFC 7235 challenges: the bearer scheme (RFC 6750), and the cookie login form.
BEARER_CHALLENGE = 'Bearer realm="wimucal"'
COOKIE_CHALLENGE = (f'Cookie realm="wimucal", form-action="/login", '
                    f'cookie-name="{sessions.SESSION_COOKIE}"')
LOGIN_HINT = "log in at /login (scripts: POST /login with username and password)"


@dataclass(frozen=True)
class Principal:
    """Who makes a request: a logged-in user or an API token."""

    actor: str  # as the audit log names it: the username, or "token:<name>"
    user: User | None = None
    token: ApiToken | None = None


class NotAuthenticated(HTTPException):
    """401: no valid credentials; pages turn it into a redirect to the login form."""

    def __init__(self, detail: str, *challenges: str) -> None:
        super().__init__(status.HTTP_401_UNAUTHORIZED, detail,
                         headers={"WWW-Authenticate": ", ".join(challenges)})


def forbidden(detail: str) -> HTTPException:
    return HTTPException(status.HTTP_403_FORBIDDEN, detail)


def _bearer(request: Request) -> str | None:
    scheme, _, credentials = request.headers.get("authorization", "").partition(" ")
    return credentials.strip() or None if scheme.lower() == "bearer" else None


async def session_user(request: Request, db: Session, settings: Settings,
                       cookie: str | None) -> User:
    """The user logged in by the session cookie; checks the CSRF token on unsafe methods."""
    if not cookie:
        bearer = _bearer(request)
        if bearer and await anyio.to_thread.run_sync(tokens.authenticate, db, bearer) is not None:
            raise forbidden("API tokens are read-only: this request needs a logged-in user; "
                            + LOGIN_HINT)
        raise NotAuthenticated(f"not logged in: {LOGIN_HINT}", COOKIE_CHALLENGE)
    # The queries run in a worker thread: on the event loop they held up every stream and
    # agent link while they ran (bench load, py-spy).
    user = await anyio.to_thread.run_sync(sessions.resolve, db, cookie)
    if user is None:
        raise NotAuthenticated("the session has ended (logged out, expired or the account "
                               f"disabled): {LOGIN_HINT}", COOKIE_CHALLENGE)
    expected = csrf.token_for(settings.secret_key, cookie)
    if request.method not in csrf.SAFE_METHODS and not await csrf.is_valid(request, expected):
        raise forbidden(f"CSRF token missing or wrong: a request made with the session cookie "
                        f"must send the {csrf.CSRF_HEADER} header or a {csrf.CSRF_FIELD} form "
                        "field, from the page's <meta name=\"csrf-token\"> or GET /api/v1/me")
    # For the pages: templates put the token in a <meta> and in every form.
    request.state.user, request.state.csrf_token = user, expected
    return user


def holds_role(user: User | None, role: str) -> bool:
    """Whether `user` may act as `role`: they hold it, or are admin (pages hide the rest)."""
    return user is not None and user.role in (role, "admin")


def check_role(user: User, role: str) -> User:
    """The user if they hold `role` or admin; else 403 naming the role."""
    if holds_role(user, role):
        return user
    raise forbidden(f"this needs the {role} role (or admin); {user.username!r} is {user.role}")


async def reader(request: Request, db: Session, settings: Settings, cookie: str | None,
                 bearer: HTTPAuthorizationCredentials | None, scope: str | None) -> Principal:
    """Anyone who may read: a logged-in user, or an API token (of `scope`, when given)."""
    if bearer is not None:
        token = await anyio.to_thread.run_sync(tokens.authenticate, db, bearer.credentials)
        if token is None:
            raise NotAuthenticated("unknown or revoked API token",
                                   f'{BEARER_CHALLENGE}, error="invalid_token"')
        if scope is not None and token.scope != scope:
            raise forbidden(f"API token {token.name!r} has scope {token.scope}; this needs "
                            f"scope {scope} (or a logged-in user)")
        return Principal(actor=f"token:{token.name}", token=token)
    if cookie:
        user = await session_user(request, db, settings, cookie)
        return Principal(actor=user.username, user=user)
    raise NotAuthenticated(f"not authenticated: send Authorization: Bearer <API token>, or "
                           f"{LOGIN_HINT}", BEARER_CHALLENGE, COOKIE_CHALLENGE)
