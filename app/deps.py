"""Dependency aliases for the routes: `SessionDep`, `HubDep`, `SettingsDep`.

The login issue adds `CurrentUser` here; a route then takes `user: CurrentUser` (one line).
"""
from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from app.services.station_hub import StationHub
from app.settings import Settings


def get_session(request: Request) -> Iterator[Session]:
    # Routes commit explicitly; anything not committed is rolled back when the session closes.
    with request.app.state.session_factory() as session:
        yield session


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_hub(request: Request) -> StationHub:
    return request.app.state.hub


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
HubDep = Annotated[StationHub, Depends(get_hub)]
