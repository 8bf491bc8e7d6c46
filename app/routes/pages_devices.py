"""Device pages: search by serial, a unit's history and trends, QA review of a calibration."""
from __future__ import annotations

from urllib.parse import urlsplit

from fastapi import APIRouter, Form, Request
from fastapi.responses import RedirectResponse, Response

from app.deps import SessionDep
from app.pages import device_view
from app.pages.templating import is_htmx, render
from app.services import Conflict, Invalid, NotFound, calibrations, devices

router = APIRouter()
SEARCH_PAGE_SIZE = 50
REVIEWER_COOKIE = "wimucal_reviewer"  # until login lands: remembers who reviews at this screen


@router.get("/devices")
def view_search(request: Request, session: SessionDep, serial: str = "", page: int = 0):
    """Exact serial (typed or scanned) opens the unit; anything else lists the matches."""
    query = serial.strip()
    try:
        if query:
            device = devices.get_device(session, query)
            return RedirectResponse(request.url_for("view_device", serial=device.serial), 303)
    except (NotFound, Invalid):
        pass
    page = max(page, 0)
    matches = devices.search_devices(session, query or None, SEARCH_PAGE_SIZE + 1,
                                     page * SEARCH_PAGE_SIZE)
    return render(request, "search.html", {
        "section": "devices", "search_serial": query, "matches": matches[:SEARCH_PAGE_SIZE],
        "page": page, "has_more": len(matches) > SEARCH_PAGE_SIZE})


@router.get("/devices/{serial}")
def view_device(request: Request, session: SessionDep, serial: str, channel: str | None = None):
    try:
        view = device_view.device_page(session, serial, channel)
    except (NotFound, Invalid) as exc:
        return render(request, "error.html", {"section": "devices", "message": exc.message,
                                              "search_serial": serial}, status_code=exc.status)
    return render(request, "device.html", {
        "section": "devices", "view": view, "search_serial": view.device.serial,
        "reviewer": request.cookies.get(REVIEWER_COOKIE, "")},
        fragment="_partials/device_trends.html")


def _local_path(url: str) -> str:
    """Only a path on this site may be a redirect target (no open redirect)."""
    parts = urlsplit(url)
    return url if not parts.scheme and not parts.netloc and url.startswith("/") else "/"


@router.post("/calibrations/{calibration_id}/review")
def review_calibration(request: Request, session: SessionDep, calibration_id: int,
                       state: str = Form(...), reviewer: str = Form(""),
                       comment: str = Form(""), next: str = Form("/")):
    try:
        calibrations.review(session, calibration_id, state, reviewer, comment.strip() or None)
    except (Invalid, Conflict, NotFound) as exc:
        context = {"calibration_id": calibration_id, "error": exc.message,
                   "reviewer": reviewer, "comment": comment, "next": next}
        if is_htmx(request):  # 200 so htmx swaps the panel with the message in it
            return render(request, "_partials/review_form.html", context)
        return render(request, "error.html", {"message": exc.message}, status_code=exc.status)
    session.commit()
    target = _local_path(next)
    if is_htmx(request):  # load the whole page again: the current version may have moved
        response = Response(status_code=200, headers={"HX-Redirect": target})
    else:
        response = RedirectResponse(target, 303)
    response.set_cookie(REVIEWER_COOKIE, reviewer.strip(), max_age=30 * 24 * 3600,
                        samesite="lax")
    return response
