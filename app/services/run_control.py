"""Start and abort runs on a station through the hub (app/services/station_hub.py).

A start the station cannot take (offline, busy) is not left dangling: the run was committed
as queued first, so the agent can never see a run id the database lacks, and it is then
marked `error` with the hub's reason before Conflict is raised. Its audit trail stays.
"""
from __future__ import annotations

from sqlalchemy.orm import Session

from app.contracts.protocol import Start
from app.models import RUN_FINISHED, Run
from app.services import Conflict, audit, runs
from app.services.station_hub import StationBusy, StationHub, StationOffline


def start_command(run: Run) -> Start:
    return Start(run_id=run.id, profile=run.profile_name, device_serial=run.device.serial,
                 orientation=run.orientation, radius_m=run.radius_m,
                 operator=run.operator or "")


async def start_on_station(session: Session, hub: StationHub, run: Run) -> Run:
    """Ask the run's station to start the (committed, queued) run; Conflict if it cannot."""
    try:
        await hub.start_run(run.station.name, start_command(run))
    except (StationOffline, StationBusy) as exc:
        runs.mark_not_started(run, str(exc))
        session.commit()
        raise Conflict(f"run {run.id} not started: {exc}") from None
    return run


async def abort(session: Session, hub: StationHub, run_id: int, reason: str, actor: str) -> Run:
    """Ask the station to stop the run. The agent's run_finished message closes it; a station
    that is offline cannot, so the run is closed as aborted here."""
    run = runs.get_run(session, run_id)
    if run.status in RUN_FINISHED:
        raise Conflict(f"run {run_id} is already {run.status}")
    audit.record(session, actor, "abort", f"run:{run_id}", {"reason": reason})
    run.abort_reason = reason
    try:
        await hub.abort_run(run.station.name, run.id, reason)
    except StationOffline as exc:
        runs.finish_run(session, run.id, "aborted", f"{reason} (station offline: {exc})")
    session.commit()
    return run
