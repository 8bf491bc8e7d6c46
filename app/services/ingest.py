"""What an agent sends, stored: one transaction per wire message, committed before the ack.

Glue between the protocol's messages (agent/protocol.py) and the run services: sync functions
for a worker thread, each opening its own session. A station may only write to its own runs.
A `ServiceError` means the message was refused as it stands (resending it will not help); any
other exception is a storage failure that a later resend may get past.
"""
from __future__ import annotations

from sqlalchemy.orm import Session, sessionmaker

from agent.protocol import Reliable, RunFinished, RunStarted, StepMessage
from app.models import RUN_FINISHED
from app.services import Conflict, runs, stations


def authenticate(session_factory: sessionmaker[Session], token: str) -> str | None:
    """The name of the station holding `token`, or None if it is unknown or revoked."""
    with session_factory() as session:
        station = stations.authenticate(session, token)
        name = station.name if station is not None else None
        session.commit()  # keeps last_seen_at
    return name


def _check_owner(session: Session, station_name: str, run_id: int) -> None:
    owner = runs.get_run(session, run_id).station.name
    if owner != station_name:
        raise Conflict(f"run {run_id} belongs to station {owner!r}, not {station_name!r}")


def store(session_factory: sessionmaker[Session], station_name: str, message: Reliable) -> bool:
    """Store one acknowledged-kind message; True if it changed anything, False for a resend."""
    with session_factory() as session:
        _check_owner(session, station_name, message.run_id)
        if isinstance(message, RunStarted):
            run = runs.get_run(session, message.run_id)
            changed = run.header is None
            # A resend whose ack was lost after the run went on to finish is a duplicate.
            if changed or run.status not in RUN_FINISHED:
                runs.mark_started(session, message.run_id, message.header)
        elif isinstance(message, StepMessage):
            t_s, table_rate_dps, codes = message.samples.arrays()
            changed = runs.store_step(session, message.run_id, index=message.index,
                                      commanded_rate_dps=message.commanded_rate_dps, t_s=t_s,
                                      table_rate_dps=table_rate_dps, codes=codes,
                                      extra=message.extra or None)
        elif isinstance(message, RunFinished):
            changed = runs.get_run(session, message.run_id).finished_at is None
            runs.finish_run(session, message.run_id, message.outcome, message.reason or None,
                            header=message.header)
        else:
            raise TypeError(f"{message.type!r} is not a stored message")
        session.commit()
    return changed
