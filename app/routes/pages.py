"""The browser pages: one router for app/main.py to include (`from app.routes.pages import
router`). It serves /static (vendored htmx, plotly.js, CSS), every page and the live stream.

Pages are outside /api/v1 and outside the OpenAPI schema: the API is the scripts' contract,
the pages are for people. Every page needs a login (`CurrentUser`; without one the browser is
sent to /login), and every form post a role and the session's CSRF token (docs/security.md).
"""
from __future__ import annotations

import anyio.from_thread
from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from markupsafe import Markup

from app.deps import CurrentUser, HubDep, SessionDep, SessionFactoryDep, SharedRendersDep
from app.pages import live_streams, quality_view
from app.pages.templating import STATIC_DIR, is_htmx, render
from app.routes import (
    live,
    pages_admin,
    pages_catalogue,
    pages_certificates,
    pages_devices,
    pages_limits,
    pages_quality,
    pages_runs,
)
from app.services import equipment

router = APIRouter(include_in_schema=False)
router.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")


@router.get("/")
def view_dashboard(request: Request, session: SessionDep, hub: HubDep,
                   session_factory: SessionFactoryDep, renders: SharedRendersDep,
                   user: CurrentUser):
    live_html = Markup(anyio.from_thread.run(live_streams.dashboard_now, request, hub,
                                             session_factory, renders, user.role))
    if is_htmx(request):
        return HTMLResponse(live_html)
    return render(request, "dashboard.html", {
        "section": "dashboard", "live_html": live_html,
        "due": quality_view.falling_due(session, equipment.today())})


for module in (pages_runs, pages_devices, pages_catalogue, pages_limits, pages_certificates,
               pages_quality, pages_admin, live):
    router.include_router(module.router)
