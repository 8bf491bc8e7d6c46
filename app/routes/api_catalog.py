"""Profiles and stations: what a script needs to know before it starts a run."""
from __future__ import annotations

from fastapi import APIRouter

from app.deps import HubDep, Reader, SessionDep
from app.schemas import ProfilePublic, StationPublic
from app.services import profiles, stations

router = APIRouter()


@router.get("/profiles", response_model=list[ProfilePublic], tags=["profiles"])
def read_profiles(session: SessionDep, _reader: Reader) -> list:
    """The test profiles a station can run."""
    return profiles.list_profiles(session)


@router.get("/stations", response_model=list[StationPublic], tags=["stations"])
def read_stations(session: SessionDep, hub: HubDep, _reader: Reader) -> list[StationPublic]:
    """Every station, with whether its agent is connected now."""
    online = hub.online_stations()
    return [StationPublic.model_validate(s).model_copy(update={"online": s.name in online})
            for s in stations.list_stations(session)]
