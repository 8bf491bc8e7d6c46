"""Certificates (any logged-in user reads them) and the equipment register (QA or admin
edit it): the certificate page and its PDF, the register, new equipment, certificates."""
from __future__ import annotations

from datetime import date

from fastapi import APIRouter, Form, Request
from fastapi.responses import HTMLResponse, Response

from app.deps import CurrentUser, QaUser, SessionDep
from app.models import EQUIPMENT_KINDS
from app.pages import certificate_view
from app.pages.templating import render, see_other
from app.services import ServiceError, certificates, equipment, stations

router = APIRouter()


@router.get("/calibrations/{calibration_id}/certificate")
def view_certificate(request: Request, session: SessionDep, _user: CurrentUser,
                     calibration_id: int):
    try:
        certificate = certificates.channel_certificate(session, calibration_id)
    except ServiceError as exc:
        return render(request, "error.html", {"message": exc.message}, status_code=exc.status)
    pdf_url = str(request.url_for("download_certificate", calibration_id=calibration_id).path)
    return HTMLResponse(certificate_view.certificate_html(request, certificate,
                                                         print_version=False, pdf_url=pdf_url))


@router.get("/calibrations/{calibration_id}/certificate.pdf")
def download_certificate(request: Request, session: SessionDep, _user: CurrentUser,
                         calibration_id: int):
    try:
        filename, body = certificate_view.channel_certificate_pdf(request, session,
                                                                  calibration_id)
    except ServiceError as exc:
        return render(request, "error.html", {"message": exc.message}, status_code=exc.status)
    return Response(body, media_type="application/pdf", headers={
        "Content-Disposition": f'attachment; filename="{filename}"'})


def _register_page(request: Request, session, errors: dict[str, str] | None = None,
                   values: dict[str, str] | None = None, status_code: int = 200):
    on = equipment.today()
    return render(request, "equipment.html", {
        "section": "equipment", "register": equipment.register_view(session, on),
        "outside": equipment.stations_outside_register(session),
        "stations": [s for s in stations.list_stations(session) if not s.revoked],
        "kinds": EQUIPMENT_KINDS, "labels": equipment.KIND_LABELS, "today": on,
        "errors": errors or {}, "values": values or {}}, status_code=status_code)


@router.get("/equipment")
def view_equipment(request: Request, session: SessionDep, _user: CurrentUser):
    return _register_page(request, session)


@router.post("/equipment")
def add_equipment(request: Request, session: SessionDep, user: QaUser,
                  station: str = Form(""), kind: str = Form(""), identifier: str = Form("")):
    try:
        equipment.register(session, station, kind, identifier, user.username)
    except ServiceError as exc:
        session.rollback()
        return _register_page(request, session, {"add": exc.message},
                              {"station": station, "kind": kind, "identifier": identifier}, 422)
    session.commit()
    return see_other(request, str(request.url_for("view_equipment").path))


@router.post("/equipment/{equipment_id}/calibrations")
def add_equipment_certificate(request: Request, session: SessionDep, user: QaUser,
                              equipment_id: int, certificate_number: str = Form(""),
                              calibrated_by: str = Form(""), calibrated_on: str = Form(""),
                              interval_days: str = Form("")):
    try:
        try:
            on, days = date.fromisoformat(calibrated_on.strip()), int(interval_days)
        except ValueError:
            raise ServiceError("calibrated on: expected a date (YYYY-MM-DD); interval: a "
                               "whole number of days") from None
        equipment.record_calibration(session, equipment_id,
                                     certificate_number=certificate_number,
                                     calibrated_by=calibrated_by, calibrated_on=on,
                                     interval_days=days, actor=user.username)
    except ServiceError as exc:
        session.rollback()
        return _register_page(request, session, {f"certificate-{equipment_id}": exc.message},
                              {"certificate_number": certificate_number,
                               "calibrated_by": calibrated_by, "calibrated_on": calibrated_on,
                               "interval_days": interval_days}, 422)
    session.commit()
    return see_other(request, str(request.url_for("view_equipment").path))
