"""Dependency aliases for the routes: `SessionDep`, `SessionFactoryDep`, `HubDep`,
`SettingsDep`, and who may act.

A route takes one line, e.g. `user: OperatorUser` or `reader: Reader`:
- `CurrentUser`: any logged-in user (session cookie; CSRF token on unsafe methods).
- `OperatorUser`, `QaUser`, `AdminUser`: a logged-in user with that role, or admin.
- `Reader`: a logged-in user or any API token (`Authorization: Bearer ...`), a `Principal`.
- `ExportReader`: a logged-in user or an API token of scope export, a `Principal`.
The security schemes below are what the OpenAPI schema shows on each route.
"""
from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from fastapi.requests import HTTPConnection
from fastapi.security import APIKeyCookie, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session, sessionmaker

from app.auth import access, csrf
from app.auth.access import Principal
from app.auth.sessions import SESSION_COOKIE
from app.models import User
from app.pages.shared_renders import SharedRenders
from app.services.station_hub import StationHub
from app.settings import Settings


def get_session(request: Request) -> Iterator[Session]:
    # Routes commit explicitly; anything not committed is rolled back when the session closes.
    with request.app.state.session_factory() as session:
        yield session


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_session_factory(connection: HTTPConnection) -> sessionmaker[Session]:
    """For what outlives the request's own session (a live stream opens sessions as it goes)."""
    return connection.app.state.session_factory


def get_hub(connection: HTTPConnection) -> StationHub:
    # An HTTPConnection, not a Request: the agents' websocket route takes the hub too.
    return connection.app.state.hub


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
def get_shared_renders(connection: HTTPConnection) -> SharedRenders:
    return connection.app.state.shared_renders


SharedRendersDep = Annotated[SharedRenders, Depends(get_shared_renders)]
SessionFactoryDep = Annotated[sessionmaker[Session], Depends(get_session_factory)]
HubDep = Annotated[StationHub, Depends(get_hub)]

session_cookie = APIKeyCookie(
    name=SESSION_COOKIE, scheme_name="SessionCookie", auto_error=False,
    description="Set by POST /login. Every POST, PUT, PATCH or DELETE made with it must also "
    f"send the session's CSRF token in the {csrf.CSRF_HEADER} header (from GET /api/v1/me).")
bearer_token = HTTPBearer(
    scheme_name="BearerToken", auto_error=False,
    description="A read-only API token from `wimucal token create` (or POST /api/v1/tokens).")
CookieDep = Annotated[str | None, Depends(session_cookie)]
BearerDep = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_token)]


async def get_current_user(request: Request, session: SessionDep, settings: SettingsDep,
                           cookie: CookieDep) -> User:
    return await access.session_user(request, session, settings, cookie)


CurrentUser = Annotated[User, Depends(get_current_user)]


def require_role(role: str):
    """A dependency: the current user if they hold `role` (or admin), else 403."""
    def user_with_role(user: CurrentUser) -> User:
        return access.check_role(user, role)
    user_with_role.__name__ = f"require_{role}"
    return user_with_role


OperatorUser = Annotated[User, Depends(require_role("operator"))]
QaUser = Annotated[User, Depends(require_role("qa"))]
AdminUser = Annotated[User, Depends(require_role("admin"))]


async def get_reader(request: Request, session: SessionDep, settings: SettingsDep,
                     cookie: CookieDep, bearer: BearerDep) -> Principal:
    return await access.reader(request, session, settings, cookie, bearer, scope=None)


async def get_export_reader(request: Request, session: SessionDep, settings: SettingsDep,
                            cookie: CookieDep, bearer: BearerDep) -> Principal:
    return await access.reader(request, session, settings, cookie, bearer, scope="export")


Reader = Annotated[Principal, Depends(get_reader)]
ExportReader = Annotated[Principal, Depends(get_export_reader)]
