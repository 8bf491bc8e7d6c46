"""Device pages: search by serial, a unit's history and trends, QA review of a calibration.

The reviewer is the logged-in QA user (or admin): a review names who made it.
"""
from __future__ import annotations

from fastapi import APIRouter, Form, Request
from fastapi.responses import RedirectResponse

from app.deps import CurrentUser, QaUser, SessionDep
from app.pages import device_view
from app.pages.templating import is_htmx, local_path, render, see_other
from app.services import Conflict, Invalid, NotFound, calibrations, devices, unit_calibrations

router = APIRouter()
SEARCH_PAGE_SIZE = 50


@router.get("/devices")
def view_search(request: Request, session: SessionDep, _user: CurrentUser, serial: str = "",
                page: int = 0):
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
def view_device(request: Request, session: SessionDep, _user: CurrentUser, serial: str,
                channel: str | None = None):
    try:
        view = device_view.device_page(session, serial, channel)
    except (NotFound, Invalid) as exc:
        return render(request, "error.html", {"section": "devices", "message": exc.message,
                                              "search_serial": serial}, status_code=exc.status)
    return render(request, "device.html", {
        "section": "devices", "view": view, "search_serial": view.device.serial},
        fragment="_partials/device_trends.html")


@router.post("/calibrations/{calibration_id}/review")
def review_calibration(request: Request, session: SessionDep, user: QaUser, calibration_id: int,
                       state: str = Form(...), comment: str = Form(""), next: str = Form("/")):
    try:
        calibrations.review(session, calibration_id, state, user.username,
                            comment.strip() or None)
    except (Invalid, Conflict, NotFound) as exc:
        context = {"calibration_id": calibration_id, "error": exc.message,
                   "comment": comment, "next": next}
        if is_htmx(request):  # 200 so htmx swaps the panel with the message in it
            return render(request, "_partials/review_form.html", context)
        return render(request, "error.html", {"message": exc.message}, status_code=exc.status)
    session.commit()
    # The whole page again (HX-Redirect for htmx): the current version may have moved.
    return see_other(request, local_path(next))


@router.post("/unit-calibrations/{unit_calibration_id}/review")
def review_unit_calibration(request: Request, session: SessionDep, user: QaUser,
                            unit_calibration_id: int, state: str = Form(...),
                            comment: str = Form("")):
    """QA approves or rejects the unit calibration as a whole; back to its device's page."""
    try:
        unit_calibrations.review(session, unit_calibration_id, state, user.username,
                                 comment.strip() or None)
        serial = unit_calibrations.get(session, unit_calibration_id).device.serial
    except (Invalid, Conflict, NotFound) as exc:
        return render(request, "error.html", {"message": exc.message}, status_code=exc.status)
    session.commit()
    return see_other(request, request.url_for("view_device", serial=serial).path
                     + f"#unit-calibration-{unit_calibration_id}")
