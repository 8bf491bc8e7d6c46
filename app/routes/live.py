"""Server-sent events for the live pages (app/pages/live_streams.py builds them).

Every stream needs a login (without one it is a 401: EventSource then stops, where a redirect
would make it retry against the login page).
"""
from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from app.deps import (
    CurrentUser,
    HubDep,
    SessionDep,
    SessionFactoryDep,
    SharedRendersDep,
)
from app.pages import dashboard, live_streams
from app.pages.sse import event_stream

router = APIRouter(prefix="/live")


@router.get("/runs/{run_id}")
async def stream_run(request: Request, session: SessionDep, hub: HubDep,
                     session_factory: SessionFactoryDep, renders: SharedRendersDep,
                     _user: CurrentUser, run_id: int, drawn_steps: int = 0) -> StreamingResponse:
    """`drawn_steps`: how many steps' samples the page drew when it was rendered."""
    last_event_id = request.headers.get("Last-Event-ID", "")
    next_trace_step = max(drawn_steps, int(last_event_id) + 1 if last_event_id.isdigit() else 0)
    return event_stream(session, live_streams.run_events(request, hub, session_factory, renders,
                                                         run_id, next_trace_step))


@router.get("/dashboard")
async def stream_dashboard(request: Request, session: SessionDep, hub: HubDep,
                           session_factory: SessionFactoryDep, renders: SharedRendersDep,
                           user: CurrentUser) -> StreamingResponse:
    render = live_streams.dashboard_renderer(request, hub, session_factory)
    return event_stream(session, live_streams.station_events(
        hub, session_factory, renders, ("dashboard", user.role), "dashboard", render))


@router.get("/stations")
async def stream_stations(request: Request, session: SessionDep, hub: HubDep,
                          session_factory: SessionFactoryDep, renders: SharedRendersDep,
                          user: CurrentUser) -> StreamingResponse:
    render = live_streams.renderer(request, hub, session_factory, "_partials/station_cards.html",
                                   lambda s, h: {"stations": dashboard.station_cards(s, h)})
    return event_stream(session, live_streams.station_events(
        hub, session_factory, renders, ("stations", user.role), "stations", render))
