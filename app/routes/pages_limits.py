"""The acceptance limits: everyone reads them (any version); QA and admins save a new version."""
from __future__ import annotations

from fastapi import APIRouter, Request
from sqlalchemy.exc import IntegrityError

from app.deps import CurrentUser, QaUser, SessionDep
from app.pages import limits_form
from app.pages.templating import render, see_other
from app.services import NotFound, ServiceError, limit_edits

router = APIRouter()


@router.get("/limits")
def view_limits(request: Request, session: SessionDep, _user: CurrentUser,
                version: int | None = None):
    try:
        page = limits_form.limits_page(session, version)
    except NotFound as exc:
        return render(request, "error.html", {"message": exc.message}, status_code=404)
    return render(request, "limits.html", {"section": "limits", "page": page})


@router.post("/limits")
async def save_limits(request: Request, session: SessionDep, user: QaUser):
    form = {key: str(value) for key, value in (await request.form()).items()}
    rows, _places = limits_form.submitted_rows(form)
    try:
        version = limit_edits.save_version(session, rows, form.get("comment", ""),
                                           user.username)
        session.commit()
    except (ServiceError, IntegrityError) as exc:
        session.rollback()
        if isinstance(exc, IntegrityError):  # another edit took the version number first
            exc = ServiceError("someone saved a new version meanwhile: reload the page and "
                               "make the edit on that version")
        return render(request, "limits.html", {
            "section": "limits", "page": limits_form.refused_page(session, form, exc)},
            status_code=422)
    return see_other(request, str(request.url_for("view_limits").path)
                     + f"?saved={version.version}")
