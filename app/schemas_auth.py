"""Request and response bodies of login, users, tokens, stations and the audit log."""
from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.schemas import OrmModel

Role = Literal["operator", "qa", "admin"]
TokenScope = Literal["export"]


class Me(BaseModel):
    username: str
    role: Role
    csrf_token: str = Field(description="Send as the X-CSRF-Token header on every POST, PUT, "
                            "PATCH or DELETE made with this session's cookie.")


class UserCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    username: str = Field(min_length=1, max_length=64)
    role: Role
    password: str = Field(min_length=12, max_length=1024)


class UserUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    role: Role | None = None
    password: str | None = Field(None, min_length=12, max_length=1024,
                                 description="A new password ends the user's sessions.")
    disabled: bool | None = Field(None, description="True ends the user's sessions.")


class UserPublic(OrmModel):
    username: str
    role: Role
    disabled: bool
    created_at: datetime
    locked_until: datetime | None


class TokenCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=64)
    scope: TokenScope = "export"


class TokenPublic(OrmModel):
    name: str
    scope: TokenScope
    created_at: datetime
    created_by: str
    revoked_at: datetime | None


class TokenCreated(TokenPublic):
    token: str = Field(description="Shown once; only its hash is stored.")


class StationCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=64)


class StationCreated(BaseModel):
    name: str
    token: str = Field(description="The agent's token; shown once, only its hash is stored.")


class AuditEventPublic(OrmModel):
    id: int
    at: datetime
    actor: str = Field(description="A username, 'token:<name>', a station, or 'server'.")
    action: str
    subject: str
    detail: dict[str, Any] | None
