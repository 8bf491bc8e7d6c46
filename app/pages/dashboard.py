"""Page queries for the dashboard and the stations page: stations with their status lights,
runs in progress with progress and time remaining, and the latest results."""
from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session, selectinload

from app.models import RUN_FINISHED, Run, Station, Step
from app.pages.outcomes import run_outcome
from app.pages.progress import Progress, run_progress
from app.services import stations
from app.services.limits import load_limits

LATEST_RESULTS_SHOWN = 12
# Below this the table is "at rest": the controller reports a small ripple even when stopped.
AT_REST_DPS = 0.5


@dataclass(frozen=True)
class Light:
    state: str    # on | off | busy | warn | alarm (static/css: .light.<state>)
    text: str


@dataclass(frozen=True)
class StationCard:
    station: Station
    online: bool
    active_run_id: int | None
    status: dict[str, Any] | None
    lights: dict[str, Light]      # connection, motion, estop


def status_lights(online: bool, status: dict[str, Any] | None) -> dict[str, Light]:
    """The three lights the paper's Data Gathering tool showed, in words as well."""
    if not online:
        return {"connection": Light("off", "offline"), "motion": Light("off", "motion unknown"),
                "estop": Light("off", "e-stop unknown")}
    status = status or {}
    rate_dps = status.get("table_rate_dps")
    if status.get("accelerating"):
        motion = Light("busy", f"moving · {rate_dps:+.0f} deg/s" if rate_dps is not None
                       else "moving")
    elif rate_dps is not None and abs(rate_dps) >= AT_REST_DPS:
        motion = Light("on", f"settled · {rate_dps:+.0f} deg/s")
    else:
        motion = Light("on", "at rest")
    estop = Light("alarm", "E-STOP pressed") if status.get("estop") else Light("on", "e-stop clear")
    return {"connection": Light("on", "connected"), "motion": motion, "estop": estop}


def station_cards(session: Session, hub) -> list[StationCard]:
    online = hub.online_stations() if hub is not None else {}
    cards = []
    for station in stations.list_stations(session):
        if station.revoked:
            continue
        live = online.get(station.name)
        status = live["status"] if live else None
        cards.append(StationCard(station, live is not None,
                                 live["active_run_id"] if live else None, status,
                                 status_lights(live is not None, status)))
    return cards


@dataclass(frozen=True)
class RunInProgress:
    run: Run
    progress: Progress
    lights: dict[str, Light]


def _elapsed_s(run: Run) -> float | None:
    if run.started_at is None:
        return None
    started = run.started_at if run.started_at.tzinfo else \
        run.started_at.replace(tzinfo=UTC)
    return (datetime.now(UTC) - started).total_seconds()


def progress_of(run: Run, status: dict[str, Any] | None, steps_stored: int) -> Progress:
    """From the station's live status when it has one for this run, else from the database."""
    snapshot = run.profile_snapshot
    if status and status.get("run_id") == run.id and status.get("steps_written") is not None:
        return run_progress(snapshot["steps"], status["steps_written"], status.get("elapsed_s"))
    return run_progress(snapshot["steps"], steps_stored, _elapsed_s(run))


def _step_counts(session: Session, run_ids: list[int]) -> dict[int, int]:
    if not run_ids:
        return {}
    return dict(session.execute(select(Step.run_id, func.count(Step.id))
                                .where(Step.run_id.in_(run_ids)).group_by(Step.run_id)).all())


def runs_in_progress(session: Session, hub) -> list[RunInProgress]:
    online = hub.online_stations() if hub is not None else {}
    runs = list(session.scalars(
        select(Run).where(Run.status.in_(("queued", "running")))
        .options(selectinload(Run.device), selectinload(Run.station)).order_by(Run.id)))
    counts = _step_counts(session, [r.id for r in runs])
    result = []
    for run in runs:
        live = online.get(run.station.name)
        status = live["status"] if live else None
        result.append(RunInProgress(run, progress_of(run, status, counts.get(run.id, 0)),
                                    status_lights(live is not None, status)))
    return result


def latest_results(session: Session) -> list[tuple[Run, str]]:
    limit_set = load_limits(session)
    runs = session.scalars(
        select(Run).where(Run.status.in_(RUN_FINISHED))
        .options(selectinload(Run.device), selectinload(Run.station),
                 selectinload(Run.calibrations))
        .order_by(Run.id.desc()).limit(LATEST_RESULTS_SHOWN))  # id: indexed, ~finish order
    return [(run, run_outcome(run, limit_set)) for run in runs]


def dashboard(session: Session, hub) -> dict[str, Any]:
    return {"stations": station_cards(session, hub),
            "in_progress": runs_in_progress(session, hub),
            "latest": latest_results(session)}
