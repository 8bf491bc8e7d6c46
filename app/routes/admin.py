"""Admin JSON API: users, API tokens, station tokens and the audit log (admins only).

Every change is written to the audit log with the admin's name. Secrets (station and API
tokens) appear once, in the response that creates them.
"""
from __future__ import annotations

from datetime import datetime

from fastapi import APIRouter, Query, status

from app.deps import AdminUser, HubDep, SessionDep
from app.routes.api_errors import Responses
from app.schemas import Message, StationPublic
from app.schemas_auth import (
    AuditEventPublic,
    StationCreate,
    StationCreated,
    TokenCreate,
    TokenCreated,
    TokenPublic,
    UserCreate,
    UserPublic,
    UserUpdate,
)
from app.services import audit, revocations, stations, tokens, users

router = APIRouter(tags=["admin"])
NOT_FOUND: Responses = {404: {"model": Message}}
CONFLICT: Responses = {409: {"model": Message, "description": "The name is taken."}}


@router.get("/users", response_model=list[UserPublic])
def read_users(session: SessionDep, _admin: AdminUser) -> list:
    return users.list_users(session)


@router.post("/users", response_model=UserPublic, status_code=status.HTTP_201_CREATED,
             responses=CONFLICT)
def create_user(session: SessionDep, admin: AdminUser, body: UserCreate):
    user = users.create_user(session, body.username, body.role, body.password)
    audit.record(session, admin.username, "user-add", f"user:{user.username}",
                 {"role": user.role})
    session.commit()
    return user


@router.patch("/users/{username}", response_model=UserPublic, responses=NOT_FOUND)
def update_user(session: SessionDep, admin: AdminUser, username: str, body: UserUpdate):
    """Change a user's role, password or disabled flag; the last two end their sessions."""
    user = users.update_user(session, username, role=body.role, password=body.password,
                             disabled=body.disabled)
    changed = body.model_dump(exclude_unset=True)
    if "password" in changed:
        changed["password"] = "changed"
    audit.record(session, admin.username, "user-update", f"user:{user.username}", changed)
    session.commit()
    return user


@router.get("/tokens", response_model=list[TokenPublic])
def read_tokens(session: SessionDep, _admin: AdminUser) -> list:
    return tokens.list_tokens(session)


@router.post("/tokens", response_model=TokenCreated, status_code=status.HTTP_201_CREATED,
             responses=CONFLICT)
def create_token(session: SessionDep, admin: AdminUser, body: TokenCreate) -> TokenCreated:
    token, plaintext = tokens.create_token(session, body.name, body.scope, admin.username)
    audit.record(session, admin.username, "token-create", f"token:{token.name}",
                 {"scope": token.scope})
    session.commit()
    return TokenCreated(**TokenPublic.model_validate(token).model_dump(), token=plaintext)


@router.post("/tokens/{name}/revoke", response_model=TokenPublic, responses=NOT_FOUND)
def revoke_token(session: SessionDep, admin: AdminUser, name: str):
    token = revocations.revoke_token(session, admin.username, name)
    session.commit()
    return token


@router.post("/stations", response_model=StationCreated, status_code=status.HTTP_201_CREATED,
             tags=["stations"], responses=CONFLICT)
def create_station(session: SessionDep, admin: AdminUser, body: StationCreate):
    station, token = stations.create_station(session, body.name)
    audit.record(session, admin.username, "station-add", f"station:{station.name}")
    session.commit()
    return StationCreated(name=station.name, token=token)


@router.post("/stations/{name}/revoke", response_model=StationPublic, tags=["stations"],
             responses=NOT_FOUND)
def revoke_station(session: SessionDep, hub: HubDep, admin: AdminUser, name: str):
    """Revoke the station's token; its connected agent, if any, is dropped (close code 4001)."""
    station = revocations.revoke_station(session, admin.username, name)
    session.commit()
    revocations.disconnect_station(hub, station.name)
    return station


@router.get("/audit", response_model=list[AuditEventPublic], tags=["audit"])
def read_audit(session: SessionDep, _admin: AdminUser,
               action: str | None = Query(None, max_length=32, description="e.g. start, "
                                          "abort, reanalyse, review, export, login"),
               actor: str | None = Query(None, max_length=128),
               subject: str | None = Query(None, max_length=128, description="e.g. run:12"),
               since: datetime | None = None,
               before_id: int | None = Query(None, ge=1, description="Page back: the "
                                             "smallest id of the previous page."),
               limit: int = Query(100, ge=1, le=1000)) -> list:
    """Who did what to which record, and when; newest first."""
    return audit.list_events(session, action=action, actor=actor, subject=subject,
                             since=since, before_id=before_id, limit=limit)
