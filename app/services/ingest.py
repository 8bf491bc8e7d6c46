"""What an agent sends, stored and committed before the ack: one transaction per wire message,
or one for a group of steps from many stations (`store_group`).

Glue between the protocol's messages (app/contracts/protocol.py) and the run services: sync
functions for a worker thread, each opening its own session. A station may only write to its own
runs. A `ServiceError` means the message was refused as it stands (resending it will not help);
`StationRevoked` that the station may no longer write at all; a SQLAlchemyError or OSError is a
storage failure that a later resend may get past.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from app.contracts.protocol import Reliable, RunFinished, RunStarted, StepMessage
from app.services import Conflict, runs, stations


def authenticate(session_factory: sessionmaker[Session], token: str) -> str | None:
    """The name of the station holding `token`, or None if it is unknown or revoked."""
    with session_factory() as session:
        station = stations.authenticate(session, token)
        name = station.name if station is not None else None
        session.commit()  # keeps last_seen_at
    return name


class StationRevoked(Exception):
    """The connection's station was revoked after its hello (e.g. by `wimucal station revoke`
    in another process): the connection must end, as a hello with its token would."""


def _check_owner(session: Session, station_name: str, run_id: int) -> None:
    owner = runs.get_run(session, run_id).station
    if owner.name != station_name:
        raise Conflict(f"run {run_id} belongs to station {owner.name!r}, not {station_name!r}")
    if owner.revoked:
        raise StationRevoked(f"station {station_name!r} is revoked")


@dataclass(frozen=True)
class Stored:
    """What storing a message did: `changed` is False for a resend of something stored.
    `step_summary` is a new step's stored summary (per channel of the run's header, from the
    database), which the live feed passes on: it holds no copy of its own that a server
    restart could lose."""

    changed: bool
    step_summary: dict[str, Any] | None = None


def _store_in(session: Session, station_name: str, message: Reliable) -> Stored:
    """Store one acknowledged-kind message in `session`, uncommitted."""
    summary = None
    _check_owner(session, station_name, message.run_id)
    if isinstance(message, RunStarted):
        changed = runs.get_run(session, message.run_id).header is None
        runs.mark_started(session, message.run_id, message.header)
    elif isinstance(message, StepMessage):
        t_s, table_rate_dps, codes = message.samples.arrays()
        step = runs.store_step(session, message.run_id, index=message.index,
                               commanded_rate_dps=message.commanded_rate_dps, t_s=t_s,
                               table_rate_dps=table_rate_dps, codes=codes,
                               extra=message.extra or None)
        changed, summary = step is not None, step.summary if step is not None else None
    elif isinstance(message, RunFinished):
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


def store_group(session_factory: sessionmaker[Session],
                items: list[tuple[str, Reliable]]) -> list[Stored | Exception]:
    """Store several stations' messages (station name, message) in one transaction: one
    commit for the group. If any message is refused or fails, the group is rolled back and
    each is stored on its own (`store`), so one message's fault stays its own. Per item: what
    `store` returns, or the exception it raised."""
    try:
        with session_factory() as session:
            results: list[Stored | Exception] = [
                _store_in(session, station, message) for station, message in items]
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
