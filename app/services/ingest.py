"""What an agent sends, checked against the run it claims, stored: one transaction per wire
message, or one for a group of steps from many stations (`store_group`), committed before the ack.

Glue between the protocol's messages (app/contracts/protocol.py) and the run services: sync
functions for a worker thread, each opening its own session. One rule: what is stored never
contradicts the run. A message is `Refused` (with a stable code, ERROR_CODES) when it names a
run that is not the station's, or one the server refused to start; when its header does not
follow the schema (app/contracts/header.py) or contradicts the run; when a step comes before the
run's run_started, lies outside the plan, or its samples disagree with their counts or go back
in time; and when it changes what is stored (a header once taken, a step). `StationRevoked`
means the station may no longer write at all; a SQLAlchemyError or OSError is a storage failure
that a later resend may get past.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError
from sqlalchemy import select, tuple_
from sqlalchemy.orm import Session, joinedload, sessionmaker

from app.contracts import header as headers
from app.contracts.protocol import (
    ERROR_CODES,
    Reliable,
    RunFinished,
    RunStarted,
    StepMessage,
)
from app.models import Run, Step
from app.services import Conflict, Invalid, NotFound, ServiceError, runs, stations


def authenticate(session_factory: sessionmaker[Session], token: str) -> str | None:
    """The name of the station holding `token`, or None if it is unknown or revoked."""
    with session_factory() as session:
        station = stations.authenticate(session, token)
        name = station.name if station is not None else None
        session.commit()  # keeps last_seen_at
    return name


class Refused(ServiceError):
    """The message is refused as it stands; `code` is its ERROR_CODES entry."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code, self.retryable = code, ERROR_CODES[code]


class StationRevoked(Exception):
    """The connection's station was revoked after its hello (e.g. by `wimucal station revoke`
    in another process): the connection must end, as a hello with its token would."""


# Every message reads its run, the run's station and its device.
_RUN_WITH_OWNERS = (joinedload(Run.station), joinedload(Run.device))


def _owned_run(session: Session, station_name: str, run_id: int) -> Run:
    try:  # one query for the run, its station and its device, unless its group loaded them
        run = runs.get_run(session, run_id, *_RUN_WITH_OWNERS)
    except NotFound as exc:
        raise Refused("unknown_run", exc.message) from None
    owner = run.station
    if owner.name != station_name:
        raise Refused("foreign_run", f"run {run_id} belongs to station {owner.name!r}, "
                                     f"not {station_name!r}")
    if owner.revoked:
        raise StationRevoked(f"station {station_name!r} is revoked")
    if runs.refused_at_start(run):
        raise Refused("run_not_started", f"run {run_id} was never started by the server "
                                         f"({run.reason}); nothing of it is stored")
    return run


def _checked_header(run: Run, header: dict[str, Any]) -> headers.RunHeader:
    try:
        parsed = headers.parse_header(header)
    except headers.HeaderError as exc:
        raise Refused("bad_header", str(exc)) from None
    try:
        headers.check_against_run(
            parsed, run_id=run.id, device_serial=run.device.serial, station=run.station.name,
            orientation=run.orientation, stimulus=run.profile_snapshot["stimulus"],
            profile=run.profile_name, planned_steps=len(run.profile_snapshot["steps"]))
    except headers.HeaderError as exc:
        raise Refused("header_mismatch", str(exc)) from None
    if run.header is not None:
        try:
            headers.check_final(header, run.header)
        except headers.HeaderError as exc:
            raise Refused("header_conflict", f"run {run.id} already holds a header: "
                                             f"{exc}") from None
    return parsed


def _started(run: Run, what: str) -> None:
    if run.header is None:
        raise Refused("before_start", f"{what} of run {run.id} before its run_started: "
                                      "send run_started first (resend this after its ack)")


def _check_step(run: Run, message: StepMessage, t_s: np.ndarray) -> None:
    _started(run, f"step {message.index}")
    planned = len(run.profile_snapshot["steps"])
    if message.index >= planned:
        raise Refused("outside_plan", f"step index {message.index}: run {run.id}'s profile "
                                      f"{run.profile_name!r} plans steps 0..{planned - 1}")
    try:
        extra = headers.StepExtra.model_validate(message.extra)
    except ValidationError as exc:
        raise Refused("bad_step", f"step {message.index} extra: "
                                  f"{exc.errors()[0]['loc']}: {exc.errors()[0]['msg']}") from None
    samples = message.samples
    problem = None
    if samples.n_samples == 0:
        problem = "holds no samples (a step without samples is not sent)"
    elif samples.n_channels != len(run.header["channels"]):  # type: ignore[index]
        problem = (f"has {samples.n_channels} channels; the run header names "
                   f"{len(run.header['channels'])}")  # type: ignore[index]
    elif extra.samples is not None and extra.samples != samples.n_samples:
        problem = f"declares {extra.samples} samples in extra but carries {samples.n_samples}"
    else:
        backwards = np.flatnonzero(np.diff(t_s) <= 0)
        if backwards.size:
            i = int(backwards[0])
            problem = (f"time does not increase: t_s[{i + 1}] = {t_s[i + 1]!r} after "
                       f"t_s[{i}] = {t_s[i]!r}")
    if problem:
        raise Refused("bad_step", f"step {message.index} {problem}")


def _store_step(session: Session, run: Run, message: StepMessage,
                stored: dict[tuple[int, int], Step] | None) -> Step | None:
    t_s, table_rate_dps, codes = message.samples.arrays()  # decoded once per step
    _check_step(run, message, t_s)
    try:
        return runs.store_step(session, run.id, index=message.index,
                               commanded_rate_dps=message.commanded_rate_dps, t_s=t_s,
                               table_rate_dps=table_rate_dps, codes=codes,
                               extra=message.extra or None, stored=stored)
    except Conflict as exc:
        raise Refused("step_conflict", exc.message) from None
    except Invalid as exc:
        raise Refused("bad_step", exc.message) from None


@dataclass(frozen=True)
class Stored:
    """What storing a message did: `changed` is False for a resend of something stored.
    `step_summary` is a new step's stored summary (per channel of the run's header, from the
    database), which the live feed passes on: it holds no copy of its own that a server
    restart could lose."""

    changed: bool
    step_summary: dict[str, Any] | None = None


def _store_in(session: Session, station_name: str, message: Reliable,
              stored_steps: dict[tuple[int, int], Step] | None = None) -> Stored:
    """Store one acknowledged-kind message in `session`, uncommitted; `stored_steps` as
    runs.store_step's `stored`."""
    summary = None
    run = _owned_run(session, station_name, message.run_id)
    if isinstance(message, RunStarted):
        _checked_header(run, message.header)
        changed = run.header is None
        if changed:
            runs.mark_started(session, message.run_id, message.header)
    elif isinstance(message, StepMessage):
        step = _store_step(session, run, message, stored_steps)
        changed, summary = step is not None, step.summary if step is not None else None
    elif isinstance(message, RunFinished):
        session.flush()  # the run's analysis reads its steps, a group's pending ones too
        if message.header is None:
            _started(run, "run_finished")
        else:  # a run_started that never came: this header becomes the run's
            _checked_header(run, message.header)
        changed = runs.report_finished(session, message.run_id, station_name=station_name,
                                       outcome=message.outcome,
                                       reason=message.reason or None,
                                       steps_total=message.steps_total,
                                       header=message.header)
    else:
        raise TypeError(f"{message.type!r} is not a stored message")
    return Stored(changed, summary)


def store(session_factory: sessionmaker[Session], station_name: str,
          message: Reliable) -> Stored:
    """Store one acknowledged-kind message and commit."""
    with session_factory() as session:
        stored = _store_in(session, station_name, message)
        session.commit()
    return stored


def _load_runs(session: Session, items: list[tuple[str, Reliable]]) -> list[Run]:
    """A group's runs with their stations and devices, in one query instead of one per
    message (on PostgreSQL each was a round trip). The caller holds the list while the group
    is stored: the session's identity map keeps only weak references, and a run let go of
    would be loaded again."""
    run_ids = {message.run_id for _, message in items}
    return list(session.scalars(select(Run).where(Run.id.in_(run_ids))
                                .options(*_RUN_WITH_OWNERS)))


def _stored_steps(session: Session,
                  items: list[tuple[str, Reliable]]) -> dict[tuple[int, int], Step]:
    """A group's steps already stored, by (run id, index): one query instead of one per step."""
    keys = {(message.run_id, message.index) for _, message in items
            if isinstance(message, StepMessage)}
    if not keys:
        return {}
    found = session.scalars(select(Step).where(tuple_(Step.run_id, Step.index).in_(keys)))
    return {(step.run_id, step.index): step for step in found}


def store_group(session_factory: sessionmaker[Session],
                items: list[tuple[str, Reliable]]) -> list[Stored | Exception]:
    """Store several stations' messages (station name, message) in one transaction: one
    commit for the group. If any message is refused or fails, the group is rolled back and
    each is stored on its own (`store`), so one message's fault stays its own. Per item: what
    `store` returns, or the exception it raised."""
    try:
        # No flush per message: the group's steps are inserted together at the commit. A step
        # sent twice within one group is then caught by the (run, index) unique constraint,
        # and the messages are stored one by one below, where the resend is seen as such.
        with session_factory() as session, session.no_autoflush:
            held = _load_runs(session, items)  # noqa: F841 - see _load_runs
            stored_steps = _stored_steps(session, items)
            results: list[Stored | Exception] = [
                _store_in(session, station, message, stored_steps) for station, message in items]
            session.commit()
        return results
    except Exception:  # noqa: BLE001 - sorted out below, message by message
        pass
    alone: list[Stored | Exception] = []
    for station, message in items:
        try:
            alone.append(store(session_factory, station, message))
        except Exception as exc:  # noqa: BLE001 - handed to that message's sender
            alone.append(exc)
    return alone
