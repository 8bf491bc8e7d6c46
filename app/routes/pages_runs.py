"""Run pages: the start form, the live page (abort), the run detail (re-analysis, downloads).

Whoever is logged in is who acts: the operator of a started run, the actor of an abort, the
user of a re-analysis (operators start and abort, QA re-analyses; admins may do both).
"""
from __future__ import annotations

from fastapi import APIRouter, Form, Request
from fastapi.responses import Response

from app.deps import CurrentUser, HubDep, OperatorUser, QaUser, SessionDep
from app.pages import downloads, run_view, start_form
from app.pages.templating import render, see_other
from app.services import Conflict, Invalid, NotFound, ServiceError, calibrations, run_control, runs

router = APIRouter()


def _form_page(request: Request, session, hub, form: start_form.StartForm, status_code=200):
    return render(request, "start.html", {
        "section": "start", "form": form, **start_form.choices(session, hub),
        "feedback": start_form.form_feedback(session, form)},
        fragment="_partials/start_form.html", status_code=status_code)


@router.get("/runs/new")
def view_start_form(request: Request, session: SessionDep, hub: HubDep, _user: CurrentUser):
    form = start_form.blank_form(start_form.propose_next(session, dict(request.query_params)))
    return _form_page(request, session, hub, form)


@router.get("/runs/new/serial")
def check_serial(request: Request, session: SessionDep, _user: CurrentUser,
                 device_serial: str = ""):
    return render(request, "_partials/serial_feedback.html",
                  {"feedback": start_form.serial_feedback(session, device_serial)})


@router.post("/runs/new")
async def start_run_from_form(request: Request, session: SessionDep, hub: HubDep,
                              user: OperatorUser):
    submitted = await request.form()
    form = start_form.blank_form({k: str(submitted.get(k, "")) for k in start_form.FIELDS})
    start_form.validate(session, hub, form, may_override=user.role == "admin")
    if form.valid:
        try:
            run = runs.create_run(
                session, station_name=form.values["station"],
                device_serial=form.cleaned["device_serial"], profile_name=form.values["profile"],
                orientation=form.cleaned["orientation"], radius_m=form.cleaned["radius_m"],
                operator=user.username, kind=form.values["kind"], actor=user.username,
                reference_override=form.cleaned.get("reference_override"))
            session.commit()
            await run_control.start_on_station(session, hub, run)
        except Conflict as exc:  # the station went busy or offline since the check
            form.errors["station"] = exc.message
        except ServiceError as exc:
            form.errors["form"] = exc.message
    if not form.valid:
        session.rollback()
        return _form_page(request, session, hub, form, status_code=422)
    return see_other(request, str(request.url_for("view_live_run", run_id=run.id).path))


@router.get("/runs/{run_id}/live")
def view_live_run(request: Request, session: SessionDep, hub: HubDep, _user: CurrentUser,
                  run_id: int):
    try:
        view = run_view.live_page(session, hub, run_id)
    except NotFound as exc:
        return render(request, "error.html", {"message": exc.message}, status_code=404)
    return render(request, "live.html", {"section": "dashboard", "view": view})


@router.post("/runs/{run_id}/abort")
async def abort_run_from_page(request: Request, session: SessionDep, hub: HubDep,
                              user: OperatorUser, run_id: int,
                              reason: str = Form("aborted by the operator from the live page")):
    try:
        await run_control.abort(session, hub, run_id, reason.strip() or "aborted",
                                actor=user.username)
    except (Conflict, NotFound) as exc:
        return render(request, "_partials/abort_result.html", {"message": exc.message},
                      status_code=exc.status)
    return render(request, "_partials/abort_result.html",
                  {"message": "Abort sent: the table stops and the run closes as aborted."})


@router.get("/runs/{run_id}")
def view_run(request: Request, session: SessionDep, _user: CurrentUser, run_id: int,
             calibration: int | None = None):
    try:
        view = run_view.detail_page(session, run_id, calibration)
    except NotFound as exc:
        return render(request, "error.html", {"message": exc.message}, status_code=404)
    return render(request, "run.html", {"section": "dashboard", "view": view},
                  fragment="_partials/run_calibration.html")


@router.post("/runs/{run_id}/reanalyse")
def reanalyse_run_from_page(request: Request, session: SessionDep, user: QaUser, run_id: int,
                  method: str = Form(...), threshold: str = Form("")):
    try:
        value = float(threshold) if threshold.strip() else None
        stored = calibrations.reanalyse(session, run_id, method, value, user.username)
    except ValueError:
        return render(request, "error.html", {
            "message": f"Threshold {threshold!r}: expected a positive number or nothing "
                       "for the method's default."}, status_code=422)
    except (Invalid, Conflict, NotFound) as exc:
        return render(request, "error.html", {"message": exc.message}, status_code=exc.status)
    session.commit()
    first = stored[0].id if stored else None
    url = str(request.url_for("view_run", run_id=run_id).path)
    return see_other(request, f"{url}?calibration={first}" if first else url)


@router.get("/runs/{run_id}/download/{kind}")
def download_run_results(request: Request, session: SessionDep, _user: CurrentUser, run_id: int,
                         kind: str, version: int | None = None):
    try:
        result = downloads.download(session, run_id, kind, version)
    except NotFound as exc:
        return render(request, "error.html", {"message": exc.message}, status_code=404)
    return Response(result.body, media_type=result.media_type, headers={
        "Content-Disposition": f'attachment; filename="{result.filename}"'})
