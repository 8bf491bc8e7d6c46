"""The browser pages: one router for app/main.py to include (`from app.routes.pages import
router`). It serves /static (vendored htmx, plotly.js, CSS), every page and the live stream.

Pages are outside /api/v1 and outside the OpenAPI schema: the API is the scripts' contract,
the pages are for people. Every page needs a login (`CurrentUser`; without one the browser is
sent to /login), and every form post a role and the session's CSRF token (docs/security.md).
"""
from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.staticfiles import StaticFiles

from app.deps import CurrentUser, HubDep, SessionDep
from app.pages import dashboard, quality_view
from app.pages.templating import STATIC_DIR, render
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
def view_dashboard(request: Request, session: SessionDep, hub: HubDep, _user: CurrentUser):
    return render(request, "dashboard.html", {
        "section": "dashboard", **dashboard.dashboard(session, hub),
        "due": quality_view.falling_due(session, equipment.today())},
        fragment="_partials/dashboard_live.html")


for module in (pages_runs, pages_devices, pages_catalogue, pages_limits, pages_certificates,
               pages_quality, pages_admin, live):
    router.include_router(module.router)
