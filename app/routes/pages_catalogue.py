"""Reference pages: stations, profiles (the acceptance limits: pages_limits.py)."""
from __future__ import annotations

from fastapi import APIRouter, Request

from app.deps import CurrentUser, HubDep, SessionDep
from app.pages import catalogue, dashboard
from app.pages.templating import render

router = APIRouter()


@router.get("/stations")
def view_stations(request: Request, session: SessionDep, hub: HubDep, _user: CurrentUser):
    return render(request, "stations.html", {
        "section": "stations", "stations": dashboard.station_cards(session, hub)},
        fragment="_partials/station_cards.html")


@router.get("/profiles")
def view_profiles(request: Request, session: SessionDep, _user: CurrentUser):
    return render(request, "profiles.html", {
        "section": "profiles", "profiles": catalogue.profile_views(session)})

