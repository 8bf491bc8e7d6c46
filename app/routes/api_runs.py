"""Runs and their steps: list, detail, start on a station, abort, raw samples download."""
from __future__ import annotations

import anyio.to_thread
from fastapi import APIRouter, Query, Request, Response, status
from fastapi.responses import PlainTextResponse

from app.auth import access
from app.contracts.rundir import format_step_csv
from app.deps import HubDep, OperatorUser, Reader, SessionDep
from app.models import Run
from app.routes.api_errors import Responses
from app.routes.api_params import Offset, RecordId, StepIndex
from app.schemas import (
    Message,
    RunAbort,
    RunAborting,
    RunCreate,
    RunDetail,
    RunPublic,
    RunStatus,
    StepPublic,
)
from app.services import run_control, runs

router = APIRouter(prefix="/runs", tags=["runs"])
NOT_FOUND: Responses = {404: {"model": Message, "description": "No such run (or step)."}}


@router.get("", response_model=list[RunPublic], responses={
    404: {"model": Message, "description": "The station or device filter names none."}})
def read_runs(session: SessionDep, _reader: Reader,
              run_status: RunStatus | None = Query(None, alias="status"),
              station: str | None = None, device_serial: str | None = None,
              limit: int = Query(100, ge=1, le=1000), offset: Offset = 0) -> list:
    """Runs, newest first, optionally filtered."""
    return runs.list_runs(session, status=run_status, station_name=station,
                          device_serial=device_serial, limit=limit, offset=offset)


@router.post("", response_model=RunDetail, status_code=status.HTTP_201_CREATED, responses={
    404: {"model": Message, "description": "Unknown station or profile."},
    409: {"model": Message, "description": "The station is offline, busy or revoked (the "
          "run is kept with status error and the reason), or its reference equipment is out "
          "of date (no run is made)."},
    422: {"model": Message, "description": "A field is malformed (serial, orientation, "
          "radius)."}})
async def create_run(session: SessionDep, hub: HubDep, user: OperatorUser, body: RunCreate):
    """Create a run and start it on the station, as the browser does; the logged-in user is
    its operator."""
    if body.reference_override is not None:
        access.check_role(user, "admin")

    def create() -> Run:  # in a worker thread: database work never holds up the event loop
        run = runs.create_run(session, station_name=body.station,
                              device_serial=body.device_serial, profile_name=body.profile,
                              orientation=body.orientation, radius_m=body.radius_m,
                              operator=user.username, kind=body.kind, actor=user.username,
                              reference_override=body.reference_override)
        session.commit()
        return run

    run = await anyio.to_thread.run_sync(create)
    return await run_control.start_on_station(session, hub, run)


@router.get("/{run_id}", response_model=RunDetail, responses=NOT_FOUND)
def read_run(session: SessionDep, _reader: Reader, run_id: RecordId):
    """The run's status, its steps so far and its calibrations."""
    return runs.get_run(session, run_id)


@router.post("/{run_id}/abort", response_model=RunAborting, status_code=202, responses={
    **NOT_FOUND, 200: {"model": RunAborting, "description": "The station was offline: the "
                                                            "run is aborted here."},
    409: {"model": Message, "description": "The run already finished."}})
async def abort_run(session: SessionDep, hub: HubDep, user: OperatorUser, run_id: RecordId,
                    response: Response, body: RunAbort | None = None):
    """Ask the station to stop the run; the run becomes aborted when the agent confirms
    (202, `status` running, `leads_to` aborted), or at once if the station is offline (200)."""
    reason = (body or RunAbort()).reason
    run = await run_control.abort(session, hub, run_id, reason, actor=user.username)
    if run.status == "aborted":
        response.status_code = 200
    return RunAborting.model_validate(run)


@router.get("/{run_id}/steps", response_model=list[StepPublic], responses=NOT_FOUND)
def read_steps(session: SessionDep, _reader: Reader, run_id: RecordId) -> list:
    return runs.get_run(session, run_id).steps


@router.get("/{run_id}/steps/{index}/samples", responses={
    **NOT_FOUND, 200: {"description": "JSON arrays, or the run directory's step CSV with "
                       "format=csv or Accept: text/csv.",
                       "content": {"application/json": {}, "text/csv": {}}}})
def read_step_samples(session: SessionDep, _reader: Reader, request: Request, run_id: RecordId,
                      index: StepIndex,
                      format: str | None = Query(None, pattern="^(json|csv)$")):
    """The step's raw samples: time, reported table rate and integer codes per channel."""
    step, data, names = runs.step_samples(session, run_id, index)
    if format == "csv" or (format is None and "text/csv" in request.headers.get("accept", "")):
        filename = f"run{run_id}_step_{index:03d}.csv"
        return PlainTextResponse(
            format_step_csv(names, data.t_s, data.table_rate_dps, data.codes),
            media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="{filename}"'})
    return {"run_id": run_id, "index": step.index, "commanded_rate_dps": step.commanded_rate_dps,
            "channels": names, "t_s": data.t_s.tolist(),
            "table_rate_dps": data.table_rate_dps.tolist(), "codes": data.codes.tolist()}
