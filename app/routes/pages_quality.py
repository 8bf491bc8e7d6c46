"""QA pages: yield and Cpk (page and CSV), the units falling due and the recalibration
intervals per device model (QA and admins set them)."""
from __future__ import annotations

from datetime import date

from fastapi import APIRouter, Form, Query, Request
from fastapi.responses import PlainTextResponse

from app.deps import CurrentUser, QaUser, SessionDep
from app.pages import quality_view
from app.pages.templating import render, see_other
from app.services import Invalid, ServiceError, capability, equipment, intervals

router = APIRouter()


def _period(start: str, end: str) -> tuple[date, date]:
    default_start, default_end = quality_view.default_period(equipment.today())
    try:
        return (date.fromisoformat(start) if start else default_start,
                date.fromisoformat(end) if end else default_end)
    except ValueError:
        raise Invalid(f"period {start!r} to {end!r}: expected dates as YYYY-MM-DD") from None


@router.get("/quality")
def view_quality(request: Request, session: SessionDep, _user: CurrentUser,
                 start: str = Query("", max_length=10), end: str = Query("", max_length=10),
                 model: str = Query("", max_length=64), channel: str = Query("", max_length=32)):
    try:
        period = _period(start, end)
        page = quality_view.quality_page(session, *period, model or None, channel or None)
    except ServiceError as exc:
        return render(request, "error.html", {"message": exc.message}, status_code=exc.status)
    return render(request, "quality.html", {"section": "quality", "page": page,
                                            "start": period[0], "end": period[1]})


@router.get("/quality.csv")
def download_quality(request: Request, session: SessionDep, _user: CurrentUser,
                     start: str = Query("", max_length=10), end: str = Query("", max_length=10),
                     model: str = Query("", max_length=64)):
    try:
        period = _period(start, end)
        result = capability.capability(session, *period, model=model or None)
    except ServiceError as exc:
        return PlainTextResponse(exc.message, status_code=exc.status)
    filename = f"yield_cpk_{period[0]}_{period[1]}.csv"
    return PlainTextResponse(quality_view.capability_csv(result), media_type="text/csv",
                             headers={"Content-Disposition": f'attachment; filename="{filename}"'})


def _due_page(request: Request, session, within_days: int | None, error: str | None = None,
              status_code: int = 200):
    on = equipment.today()
    return render(request, "units_due.html", {
        "section": "due", "units": intervals.units_due(session, on, within_days),
        "within_days": within_days, "intervals": intervals.list_intervals(session),
        "error": error}, status_code=status_code)


@router.get("/units-due")
def view_units_due(request: Request, session: SessionDep, _user: CurrentUser,
                   within_days: int | None = Query(None, ge=0, le=3650)):
    return _due_page(request, session, within_days)


@router.post("/intervals")
def set_interval(request: Request, session: SessionDep, user: QaUser,
                 device_model: str = Form(""), interval_days: str = Form("")):
    try:
        try:
            days = int(interval_days)
        except ValueError:
            raise Invalid(f"interval {interval_days!r}: expected a whole number of days") \
                from None
        intervals.set_interval(session, device_model, days, user.username)
    except ServiceError as exc:
        session.rollback()
        return _due_page(request, session, None, exc.message, 422)
    session.commit()
    return see_other(request, str(request.url_for("view_units_due").path) + "#intervals")
