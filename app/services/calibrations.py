"""Calibrations: immutable, versioned per (run, channel), reviewed by QA through appended events.

A re-analysis adds a version; nothing is overwritten. Each version records the acceptance-limits
version current when it was made (services/limits.py), and the calibrations of a verification
run are compared with the unit's calibration in force (services/verification.py), never
becoming it. A calibration's `qa_state` column caches
the state of its latest review event, updated in the same transaction as the event is added,
so queries can filter on it; the events are the history.
"""
from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import func, select, text
from sqlalchemy.orm import Session

from app.calibration.stimulus import STIMULUS_KIND
from app.contracts.calibration import ChannelCalibration
from app.models import Calibration, CalibrationReview, Device, Run, utcnow
from app.services import Conflict, Invalid, NotFound, audit, devices, engine_pool, verification
from app.services import runs as runs_service
from app.services.limits import current_version

METHODS = ("robust", "slope")
REVIEW_STATES = ("approved", "rejected")
# Runs whose calibrations may become a unit's conversion values; a verification run checks
# the values in force (services/verification.py) and never replaces them.
CALIBRATING_KINDS = ("calibration", "rerun")
# The azimuth program validates by integration and a static position has one stimulus: no
# line to fit (a static run feeds the unit model, app/calibration/unit).
NO_FIT_STIMULI = ("azimuth", "static")
# Serialises review events on PostgreSQL so their ids commit in order (services/export.py).
REVIEW_LOCK_KEY = 0x57494D55  # "WIMU"


def _analyse(session: Session, run: Run, method: str,
             threshold: float | None) -> list[ChannelCalibration]:
    """The engine's results for the stored run; reads only."""
    run_data = runs_service.load_run_data(session, run.id)
    try:
        return engine_pool.calibrate(run_data, method=method, threshold=threshold)
    except ValueError as exc:
        raise Invalid(f"run {run.id} cannot be analysed: {exc}") from None


def _store(session: Session, run: Run, results: list[ChannelCalibration], method: str,
           threshold: float | None, user: str) -> list[Calibration]:
    latest = dict(session.execute(
        select(Calibration.channel, func.max(Calibration.version))
        .where(Calibration.run_id == run.id).group_by(Calibration.channel)).all())
    limits_version = current_version(session)
    stored = []
    for result in results:
        calibration = Calibration(
            run_id=run.id, channel=result.channel,
            version=latest.get(result.channel, 0) + 1, method=method, threshold=threshold,
            algorithm_version=result.algorithm_version, unit=result.unit, role=result.role,
            sensitivity=result.sensitivity, sensitivity_stderr=result.sensitivity_stderr,
            zero_offset_lsb=result.zero_offset_lsb,
            zero_offset_stderr=result.zero_offset_stderr,
            nonlinearity_pct_fs=result.nonlinearity_pct_fs, result=result.to_dict(),
            created_by=user, qa_state="pending", limits_version=limits_version)
        session.add(calibration)
        stored.append(calibration)
    session.flush()
    if run.kind == "verification":
        verification.verify(session, run, stored, _in_force(session, run))
    return stored


def _in_force(session: Session, run: Run) -> list[Calibration]:
    try:
        return current_for_device(session, run.device.serial)[1]
    except NotFound:
        return []


@dataclass(frozen=True)
class FirstAnalysis:
    """What the engine made of a run that just completed, before anything is stored: its
    results, or why there are none (the run's reason then)."""
    results: list[ChannelCalibration]
    failure: str | None = None


def analyse_finished_run(session: Session, run: Run) -> FirstAnalysis:
    """The engine's results for a run that just completed (called by finish_run); reads only,
    so the caller can run it before its transaction writes anything (see finish_run).

    A run the engine cannot analyse still completed: the reason says why it has no
    calibrations, and its raw steps stay for QA to re-analyse.
    """
    if run.profile_snapshot["stimulus"] in NO_FIT_STIMULI:
        return FirstAnalysis([])
    try:
        results = _analyse(session, run, "robust", None)
    except Invalid as exc:
        return FirstAnalysis([], f"analysis failed: {exc.message}")
    return FirstAnalysis(results, None if results else _why_none(run))


def store_first_analysis(session: Session, run: Run,
                         analysis: FirstAnalysis) -> list[Calibration]:
    """Version 1 of each channel from `analysis`, or its failure as the run's reason."""
    if analysis.failure is not None:
        run.reason = analysis.failure
    if not analysis.results:
        return []
    return _store(session, run, analysis.results, "robust", None, "server")


def _why_none(run: Run) -> str:
    stimulus = run.profile_snapshot["stimulus"]
    kinds = sorted({c["kind"] for c in (run.header or {}).get("channels", [])})
    return (f"no calibration: a {stimulus} run calibrates its "
            f"{STIMULUS_KIND.get(stimulus, '?')} channels, and its header names none "
            f"(kinds: {', '.join(kinds) or 'none'})")


def reanalyse(session: Session, run_id: int, method: str, threshold: float | None,
              user: str) -> list[Calibration]:
    """A new version of every channel, computed with `method` and `threshold`."""
    if method not in METHODS:
        raise Invalid(f"method {method!r}: expected one of {', '.join(METHODS)}")
    run = runs_service.get_run(session, run_id)
    if run.status != "completed":
        raise Conflict(f"run {run_id} is {run.status}; only a completed run is re-analysed")
    if run.profile_snapshot["stimulus"] in NO_FIT_STIMULI:
        raise Conflict(f"run {run_id} is an {run.profile_snapshot['stimulus']} validation run; "
                       "it has no calibration to fit")
    stored = _store(session, run, _analyse(session, run, method, threshold), method,
                    threshold, user)
    if not stored:
        raise Conflict(f"run {run_id}: {_why_none(run)}")
    audit.record(session, user, "reanalyse", f"run:{run_id}",
                 {"method": method, "threshold": threshold,
                  "calibration_ids": [c.id for c in stored]})
    return stored


def get_calibration(session: Session, calibration_id: int) -> Calibration:
    calibration = session.get(Calibration, calibration_id)
    if calibration is None:
        raise NotFound(f"no calibration with id {calibration_id}")
    return calibration


def list_for_run(session: Session, run_id: int) -> list[Calibration]:
    runs_service.get_run(session, run_id)
    return list(session.scalars(select(Calibration).where(Calibration.run_id == run_id)
                                .order_by(Calibration.channel, Calibration.version)))


def begin_review(session: Session, state: str, reviewer: str) -> str:
    """Check a QA decision's state and reviewer and take the review lock; the reviewer's name.

    One lock for per-channel and unit calibration reviews: each feed's ids commit in order.
    """
    if state not in REVIEW_STATES:
        raise Invalid(f"review state {state!r}: expected one of {', '.join(REVIEW_STATES)}")
    if not (reviewer or "").strip():
        raise Invalid("reviewer: expected the name of the person reviewing")
    if session.get_bind().dialect.name == "postgresql":
        session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": REVIEW_LOCK_KEY})
    return reviewer.strip()


def review(session: Session, calibration_id: int, state: str, reviewer: str,
           comment: str | None) -> CalibrationReview:
    """Append a QA decision (approved or rejected) and update the cached state."""
    reviewer = begin_review(session, state, reviewer)
    calibration = get_calibration(session, calibration_id)
    if calibration.qa_state == state:
        raise Conflict(f"calibration {calibration_id} is already {state}")
    event = CalibrationReview(calibration_id=calibration.id, state=state,
                              reviewer=reviewer.strip(), comment=comment, created_at=utcnow())
    session.add(event)
    calibration.qa_state = state
    session.flush()
    audit.record(session, reviewer.strip(), "review", f"calibration:{calibration_id}",
                 {"state": state, "comment": comment, "review_id": event.id})
    return event


def current_for_device(session: Session, serial: str) -> tuple[Device, list[Calibration]]:
    """Per channel, the approved aligned-axis calibration of the unit's newest calibrating run.

    "Newest" is by run creation time (then run id, then version): a re-run supersedes an
    older run once its values are approved. Raises NotFound when nothing is approved.
    """
    device = devices.get_device(session, serial)
    rows = session.scalars(
        select(Calibration).join(Run, Run.id == Calibration.run_id)
        .where(Run.device_id == device.id, Run.kind.in_(CALIBRATING_KINDS),
               Calibration.role == "aligned", Calibration.qa_state == "approved")
        .order_by(Calibration.channel, Run.created_at.desc(), Run.id.desc(),
                  Calibration.version.desc()))
    current: dict[str, Calibration] = {}
    for calibration in rows:
        current.setdefault(calibration.channel, calibration)
    if not current:
        raise NotFound(f"device {device.serial!r} has no approved calibration yet; a QA "
                       "reviewer must approve one of its calibrations first")
    return device, list(current.values())
