"""Runs and their steps: create, start, store each step idempotently, finish, reload for analysis.

Status moves queued -> running -> completed | aborted | error, and a finished run stays
finished (the first outcome wins; a repeat of the same outcome is a no-op). Steps are stored
once per (run, index): a re-sent step with the same content is acknowledged again, a different
payload for a stored index is refused.

What a station reports about a run the server has already closed (aborted here while the
station was offline, say) is still taken: its header and steps are stored, the server's
outcome is kept, and the disagreement goes into the run's reason and the audit log
(`report_finished`, "station-report" events), so every report can be acknowledged.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload
from sqlalchemy.orm.interfaces import ORMOption

from app.contracts.orientation import Mount, OrientationError
from app.contracts.rundir import Channel, RunData, StepData
from app.models import RUN_FINISHED, RUN_KINDS, Run, Step, StepSamples, utcnow
from app.services import (
    Conflict,
    Invalid,
    NotFound,
    audit,
    calibrations,
    devices,
    equipment,
    profiles,
    stations,
    unit_calibrations,
)
from app.services import samples as samples_codec

FINISH_OUTCOMES = RUN_FINISHED
# The reason of a run the server could not hand to its station (app/services/run_control.py).
NOT_STARTED = "not started: "


def create_run(session: Session, *, station_name: str, device_serial: str, profile_name: str,
               orientation: str, radius_m: float | None, operator: str | None,
               kind: str = "calibration", actor: str | None = None,
               reference_override: str | None = None) -> Run:
    """A queued run; raises Invalid/NotFound with what was expected, Conflict when the
    station's reference equipment is out of date (services/equipment.py) unless
    `reference_override` gives an admin's reason (the caller checks the role)."""
    station = stations.get_station(session, station_name)
    if station.revoked:
        raise Conflict(f"station {station_name!r} is revoked and cannot run tests")
    profile = profiles.get_profile(session, profile_name)
    if kind not in RUN_KINDS:
        raise Invalid(f"run kind {kind!r}: expected one of {', '.join(RUN_KINDS)}")
    try:
        mount = Mount.parse(orientation)
    except OrientationError as exc:
        raise Invalid(str(exc)) from None
    if radius_m is not None and not (math.isfinite(radius_m) and radius_m > 0):
        raise Invalid(f"radius_m {radius_m!r}: expected a positive number of metres")
    device = devices.get_or_create_device(session, device_serial)
    run = Run(device=device, station=station, profile_name=profile.name,
              profile_snapshot=profiles.snapshot(profile, radius_m), orientation=str(mount),
              radius_m=radius_m, operator=operator, kind=kind, status="queued")
    session.add(run)
    session.flush()
    audit.record(session, actor or operator or station.name, "start", f"run:{run.id}",
                 {"station": station.name, "device_serial": device.serial,
                  "profile": profile.name, "kind": kind})
    equipment.attach_references(session, run, profile.needs_radius,
                                actor=actor or operator or station.name,
                                override_reason=reference_override)
    return run


def get_run(session: Session, run_id: int, *options: ORMOption) -> Run:
    run = session.get(Run, run_id, options=options)
    if run is None:
        raise NotFound(f"no run with id {run_id}")
    return run


def mark_not_started(run: Run, why: str) -> None:
    """The station could not take the run (offline, busy): it ends here, never started."""
    run.status, run.finished_at, run.reason = "error", utcnow(), f"{NOT_STARTED}{why}"


def refused_at_start(run: Run) -> bool:
    """Whether the server refused to start this run, so nothing of a station's is its own."""
    return (run.status == "error" and run.started_at is None and run.header is None
            and (run.reason or "").startswith(NOT_STARTED))


def list_runs(session: Session, *, status: str | None, station_name: str | None,
              device_serial: str | None, limit: int, offset: int) -> list[Run]:
    statement = select(Run).options(selectinload(Run.device), selectinload(Run.station))
    if status:
        statement = statement.where(Run.status == status)
    if station_name:
        statement = statement.where(Run.station_id == stations.get_station(session,
                                                                            station_name).id)
    if device_serial:
        statement = statement.where(
            Run.device_id == devices.get_device(session, device_serial).id)
    return list(session.scalars(statement.order_by(Run.id.desc()).limit(limit).offset(offset)))


def mark_started(session: Session, run_id: int, header: dict[str, Any]) -> Run:
    """The agent began the run: keep its run.json header (software version, packet counts).

    A run the server closed before this report keeps its status, and its first header."""
    run = get_run(session, run_id)
    if run.status in RUN_FINISHED and run.header is not None:
        return run
    channels = header.get("channels") if isinstance(header, dict) else None
    if not isinstance(channels, list) or not all(
            isinstance(c, dict) and {"name", "kind", "unit"} <= c.keys() for c in channels):
        raise Invalid("run header: expected 'channels', a list of {name, kind, unit}")
    if header.get("stimulus") != run.profile_snapshot["stimulus"]:
        raise Invalid(f"run header: stimulus {header.get('stimulus')!r}; run {run_id}'s "
                      f"profile {run.profile_name!r} applies {run.profile_snapshot['stimulus']!r}")
    run.header = header
    run.software_version = str(header.get("software_version") or "") or None
    if header.get("device_model") and not run.device.model:
        run.device.model = str(header["device_model"])
    if run.status == "queued":
        run.status, run.started_at = "running", utcnow()
    return run


def _channel_names(run: Run) -> list[str] | None:
    return [c["name"] for c in run.header["channels"]] if run.header else None


def store_step(session: Session, run_id: int, *, index: int, commanded_rate_dps: float,
               t_s, table_rate_dps, codes, extra: dict | None = None,
               stored: dict[tuple[int, int], Step] | None = None) -> Step | None:
    """Store one step; the new Step, or None if this exact step was already stored.
    `stored`, when given, holds every step already stored among those the caller is storing,
    by (run id, index), looked up together: one query for a group of steps, not one each."""
    run = get_run(session, run_id)
    if not isinstance(index, int) or index < 0:
        raise Invalid(f"step index {index!r}: expected an integer >= 0")
    if not math.isfinite(commanded_rate_dps):
        raise Invalid(f"step {index}: commanded_rate_dps must be a finite number")
    names = _channel_names(run)
    data = samples_codec.validate(t_s, table_rate_dps, codes, len(names) if names else None)
    digest = samples_codec.content_sha256(commanded_rate_dps, data)
    if stored is None:
        existing = session.scalar(select(Step).where(Step.run_id == run_id, Step.index == index))
    else:
        existing = stored.get((run_id, index))
    if existing is not None:
        if existing.content_sha256 != digest or (existing.extra or None) != (extra or None):
            raise Conflict(f"run {run_id} step {index} is already stored with a different "
                           "payload; a step is stored once and never replaced")
        return None
    if run.status == "completed":  # kept, but version 1 of the calibrations was fitted without it
        audit.record(session, run.station.name, "station-report", f"run:{run_id}",
                     {"step": index, "note": "arrived after the run was completed and analysed; "
                                             "the calibrations stored so far do not use it"})
    step = Step(run_id=run_id, index=index, commanded_rate_dps=float(commanded_rate_dps),
                n_samples=len(data.t_s), summary=samples_codec.summarise(names or [], data),
                extra=extra, content_sha256=digest,
                samples_row=StepSamples(encoding=samples_codec.ENCODING,
                                        data=samples_codec.encode(data)))
    session.add(step)  # inserted at the next flush: a group of steps goes in together
    return step


# Packet counts go into Integer columns: anything else in a header is not a count we keep.
_COUNT_MAX = 2**31 - 1


def _count(value: Any) -> int | None:
    valid = isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= _COUNT_MAX
    return value if valid else None


def _packet_counts(header: dict | None) -> tuple[int | None, int | None]:
    # The capture's final run.json holds {"packets": {"accepted": n, "rejected": {reason: n}}}
    # (agent/capture.py, written at teardown).
    counts = (header or {}).get("packets")
    if not isinstance(counts, dict):
        return None, None
    rejected = counts.get("rejected")
    if isinstance(rejected, dict):
        parts = [_count(v) for v in rejected.values()]
        rejected = None if None in parts else sum(p for p in parts if p is not None)
    return _count(counts.get("accepted")), _count(rejected)


def finish_run(session: Session, run_id: int, outcome: str, reason: str | None,
               header: dict | None = None) -> Run:
    """Close the run; for "completed" analyse it and store version 1 of each channel."""
    if outcome not in FINISH_OUTCOMES:
        raise Invalid(f"run outcome {outcome!r}: expected one of {', '.join(FINISH_OUTCOMES)}")
    run = get_run(session, run_id)
    if run.status in RUN_FINISHED:
        if _same_outcome(run.status, outcome):
            return run
        raise Conflict(f"run {run_id} already finished as {run.status}; cannot mark it {outcome}")
    # Everything read, and the analysis done, before this call's first write: on SQLite that
    # write takes the database's write lock, which every station's step commits then wait for
    # (a server's first analysis, scipy's import included, held it 1.5 s on a loaded machine,
    # and step acks queued behind it). What the caller has pending (an import's steps) is
    # written first: the analysis reads it.
    session.flush()
    with session.no_autoflush:
        if header is not None:
            run.header = header
        run.packets_accepted, run.packets_rejected = _packet_counts(run.header)
        analysis = None
        if outcome == "completed":
            outcome, reason = _completeness(session, run, reason)
        if outcome == "completed":
            analysis = calibrations.analyse_finished_run(session, run)
    run.status, run.reason, run.finished_at = outcome, reason, utcnow()
    if analysis is not None:
        calibrations.store_first_analysis(session, run, analysis)
        session.flush()
        unit_calibrations.after_run(session, run)
    return run


def _same_outcome(status: str, outcome: str) -> bool:
    """A station's "completed" is what the server stored as "incomplete" (steps missing)."""
    return status == outcome or (status, outcome) == ("incomplete", "completed")


def _completeness(session: Session, run: Run, reason: str | None) -> tuple[str, str | None]:
    """("completed", reason), or ("incomplete", why) when fewer steps are stored than the
    header's steps_total planned (some were refused or lost): such a run is not calibrated,
    since its calibration would pretend to a complete profile."""
    planned = (run.header or {}).get("steps_total")
    if not isinstance(planned, int) or isinstance(planned, bool):
        return "completed", reason
    stored = set(session.scalars(select(Step.index).where(Step.run_id == run.id)))
    missing = [index for index in range(planned) if index not in stored]
    if not missing:
        return "completed", reason
    shown = ", ".join(str(i) for i in missing[:10]) + (", ..." if len(missing) > 10 else "")
    why = (f"incomplete: {planned - len(missing)} of {planned} planned steps stored (missing "
           f"{shown}); not calibrated: run the profile again")
    return "incomplete", why if not reason else f"{reason}; {why}"


def report_finished(session: Session, run_id: int, *, station_name: str, outcome: str,
                    reason: str | None, steps_total: int, header: dict | None) -> bool:
    """The station's run_finished; True if it changed anything (False for a resend).

    An open run is finished with it. A run the server already closed keeps its outcome; what
    is new is stored (the station's final header and packet counts, unless the run is
    completed and analysed on them) and a different outcome is recorded, once, in the reason
    and as a "station-report" audit event."""
    run = get_run(session, run_id)
    if run.finished_at is None:
        finish_run(session, run_id, outcome, reason, header=header)
        return True
    changed = False
    if header is not None and header != run.header and run.status != "completed":
        run.header = header
        run.packets_accepted, run.packets_rejected = _packet_counts(header)
        changed = True
    if not _same_outcome(run.status, outcome):
        note = (f"{run.status} on the server before the station reported; the station "
                f"reported {outcome} with {steps_total} steps"
                + (f" ({reason})" if reason else ""))
        if note not in (run.reason or ""):
            run.reason = f"{run.reason}; {note}" if run.reason else note
            audit.record(session, station_name, "station-report", f"run:{run_id}",
                         {"server_outcome": run.status, "station_outcome": outcome,
                          "station_reason": reason, "steps_total": steps_total})
            changed = True
    return changed


def load_run_data(session: Session, run_id: int) -> RunData:
    """The stored run as the calibration engine's input, raw samples decoded."""
    run = get_run(session, run_id)
    if not run.header:
        raise Conflict(f"run {run_id} has no header: the agent never started it")
    rows = session.execute(
        select(Step, StepSamples).join(StepSamples, StepSamples.step_id == Step.id)
        .where(Step.run_id == run_id).order_by(Step.index)).all()
    steps = []
    for step, attachment in rows:
        data = samples_codec.decode(attachment.encoding, attachment.data)
        steps.append(StepData(index=step.index, commanded_rate_dps=step.commanded_rate_dps,
                              t_s=data.t_s, table_rate_dps=data.table_rate_dps,
                              codes=data.codes.astype("int64")))
    header = {**run.header, "steps": [
        {"index": s.index, "commanded_rate_dps": s.commanded_rate_dps} for s, _ in rows]}
    channels = [Channel(c["name"], c["kind"], c["unit"]) for c in header["channels"]]
    return RunData(path=Path(f"run-{run_id}"), header=header, channels=channels, steps=steps)


def step_samples(session: Session, run_id: int,
                 index: int) -> tuple[Step, samples_codec.Samples, list[str]]:
    """One step's decoded raw samples and the channel names of its columns."""
    run = get_run(session, run_id)
    row = session.execute(
        select(Step, StepSamples).join(StepSamples, StepSamples.step_id == Step.id)
        .where(Step.run_id == run_id, Step.index == index)).first()
    if row is None:
        raise NotFound(f"run {run_id} has no step {index}")
    step, attachment = row
    return step, samples_codec.decode(attachment.encoding, attachment.data), \
        _channel_names(run) or []
