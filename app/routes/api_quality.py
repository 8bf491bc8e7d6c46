"""The quality system for scripts: certificates as PDF, the equipment register, units due,
and yield and Cpk (JSON or CSV)."""
from __future__ import annotations

from datetime import date

from fastapi import APIRouter, Query, Request
from fastapi.responses import PlainTextResponse, Response

from app.deps import Reader, SessionDep
from app.pages import certificate_view, quality_view
from app.routes.api_params import RecordId
from app.schemas import Message
from app.schemas_quality import (
    CapabilityRow,
    EquipmentPublic,
    UnitDuePublic,
    VerificationPublic,
    VerificationResultPublic,
)
from app.services import Conflict, capability, equipment, intervals, runs, verification

router = APIRouter(tags=["quality"])


@router.get("/calibrations/{calibration_id}/certificate", responses={
    200: {"description": "The certificate as PDF.", "content": {"application/pdf": {}}},
    404: {"model": Message}, 409: {"model": Message, "description": "Not approved."},
    503: {"model": Message, "description": "The server cannot print PDFs (no Chromium)."}})
def read_certificate(request: Request, session: SessionDep, _reader: Reader,
                     calibration_id: RecordId):
    """The calibration certificate of an approved channel calibration (stable number
    WC-<id>): values with expanded uncertainty, procedure, reference equipment, approval."""
    filename, body = certificate_view.channel_certificate_pdf(request, session, calibration_id)
    return Response(body, media_type="application/pdf", headers={
        "Content-Disposition": f'attachment; filename="{filename}"'})


@router.get("/runs/{run_id}/verification", response_model=VerificationPublic,
            responses={404: {"model": Message}, 409: {"model": Message, "description":
                                                      "Not a verification run."}})
def read_verification(session: SessionDep, _reader: Reader,
                      run_id: RecordId) -> VerificationPublic:
    """A verification run's comparison with the unit's calibration in force
    (app/services/verification.py)."""
    run = runs.get_run(session, run_id)
    if run.kind != "verification":
        raise Conflict(f"run {run_id} is a {run.kind} run, not a verification")
    verdict = verification.verdict(session, run_id)
    return VerificationPublic(run_id=run_id, outcome=verdict.outcome, results=[
        VerificationResultPublic.model_validate(r) for r in verdict.results])


@router.get("/equipment", response_model=list[EquipmentPublic])
def read_equipment(session: SessionDep, _reader: Reader) -> list[EquipmentPublic]:
    """Every station's reference equipment in service, with its certificate in force."""
    rows = []
    for item in equipment.register_view(session, equipment.today()):
        cal = item.calibration
        rows.append(EquipmentPublic(
            id=item.equipment.id, station=item.equipment.station.name,
            kind=item.equipment.kind, identifier=item.equipment.identifier,
            certificate_number=cal.certificate_number if cal else None,
            calibrated_by=cal.calibrated_by if cal else None,
            calibrated_on=cal.calibrated_on if cal else None,
            due_on=cal.due_on if cal else None, state=item.state, days_left=item.days_left))
    return rows


@router.get("/units-due", response_model=list[UnitDuePublic])
def read_units_due(session: SessionDep, _reader: Reader,
                   within_days: int | None = Query(None, ge=0, le=3650, description=
                                                   "Only units due within this many days "
                                                   "(and overdue); omit for every unit.")
                   ) -> list[UnitDuePublic]:
    """Calibrated units and when each falls due for recalibration, soonest first."""
    return [UnitDuePublic(device_serial=d.device.serial, device_model=d.device.model,
                          calibrated_on=d.calibrated_on, interval_days=d.interval_days,
                          due_on=d.due_on, days_left=d.days_left, state=d.state)
            for d in intervals.units_due(session, equipment.today(), within_days)]


@router.get("/quality/capability", response_model=list[CapabilityRow], responses={
    200: {"description": "JSON rows, or CSV with format=csv.", "content": {"text/csv": {}}},
    422: {"model": Message, "description": "The period ends before it starts."}})
def read_capability(session: SessionDep, _reader: Reader,
                    start: date | None = Query(None, description="First day (UTC); default "
                                               "90 days ago."),
                    end: date | None = Query(None, description="Day after the last; default "
                                             "tomorrow."),
                    model: str | None = Query(None, max_length=64, description="One device "
                                              "model; omit for every model."),
                    format: str | None = Query(None, pattern="^(json|csv)$")):
    """Yield and Cp/Cpk per device model, channel and quantity over the period
    (app/services/capability.py defines them)."""
    default_start, default_end = quality_view.default_period(equipment.today())
    start, end = start or default_start, end or default_end
    result = capability.capability(session, start, end, model=model)
    if format == "csv":
        return PlainTextResponse(quality_view.capability_csv(result), media_type="text/csv")
    return [CapabilityRow.model_validate(row) for row in result.csv_rows()]
