"""The server's side of the agent link: online stations, their commands, and the live feed.

`StationHub.serve_agent` runs one agent connection (docs/agent-protocol.md): the hello is
authenticated with the station token, then every run_started / step / run_finished is stored
through `ingest` in a worker thread and acknowledged only after its commit. A resend of
something already stored is acknowledged again without storing it twice. A refused message
gets an `error` naming it and no ack; a storage failure (the database or its disk) closes the
connection (1011) so the agent reconnects with backoff and resends.

`start_run` / `abort_run` send commands to a station (StationOffline, StationBusy);
`drop_station` ends a revoked station's connection (4001 "station revoked"), and a station
revoked elsewhere (another process) is dropped at its next stored message.
`subscribe` is the live feed for pages: the latest snapshot at once, then per-step deltas and
throttled status, and a distinct `final` event when a run ends.
"""
from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import OrderedDict, deque
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import anyio.to_thread
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from starlette.websockets import WebSocket, WebSocketDisconnect

from app.contracts.protocol import (
    CLOSE_BAD_HELLO,
    CLOSE_BAD_TOKEN,
    CLOSE_BAD_VERSION,
    CLOSE_REPLACED,
    CLOSE_STORAGE_FAILED,
    PROTOCOL_VERSION,
    Abort,
    Ack,
    AgentError,
    Hello,
    ProtocolError,
    RunFinished,
    RunStarted,
    Start,
    Status,
    StepMessage,
    Welcome,
    ack_subject,
    parse_agent_message,
    refusal,
)
from app.services import ServiceError, ingest

log = logging.getLogger(__name__)

HELLO_TIMEOUT_S = 10.0
LIVE_STATUS_INTERVAL_S = 0.15   # one station framework's figure: smooth, and cheap to render
RECENT_RUNS_KEPT = 256          # finished runs whose final event a late subscriber still gets
SUBSCRIBER_BACKLOG_MAX = 10_000  # a subscriber this far behind is ended with "overflow"
REVOKED_REASON = "station revoked"


class StationOffline(Exception):
    """The station has no agent connected."""


class StationBusy(Exception):
    """The station is already running a run."""


@dataclass
class _Connection:
    station: str
    websocket: WebSocket
    send_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    active_run_id: int | None = None
    status: dict[str, Any] | None = None
    closed: bool = False  # by the server (drop_station): later sends have no one to reach

    async def send(self, message) -> None:
        async with self.send_lock:
            if not self.closed:
                await self.websocket.send_text(message.to_json())


@dataclass
class _RunLive:
    run_id: int
    station: str
    status: dict[str, Any] | None = None
    steps: list[dict[str, Any]] = field(default_factory=list)
    final: dict[str, Any] | None = None


class _Subscription:
    """One watcher's queue: events in order, a newer status replacing an undelivered one."""

    def __init__(self) -> None:
        self.events: deque[dict[str, Any]] = deque()
        self.wake = asyncio.Event()
        self.overflowed = False

    def push(self, event: dict[str, Any]) -> None:
        if event["type"] == "status":
            for i, queued in enumerate(self.events):
                if queued["type"] == "status":
                    self.events[i] = event
                    return
        if len(self.events) >= SUBSCRIBER_BACKLOG_MAX:
            self.overflowed = True
        else:
            self.events.append(event)
        self.wake.set()


def _topic(run_id: int | None, station: str | None) -> tuple[str, Any]:
    if (run_id is None) == (station is None):
        raise ValueError("subscribe to exactly one of run_id or station")
    return ("run", run_id) if run_id is not None else ("station", station)


def _step_event(message: StepMessage, summary: dict[str, Any]) -> dict[str, Any]:
    # From the step as stored: its channels are the run header's, read from the database, so
    # a run this server meets mid-way (after a restart, say) is described like any other.
    return {"type": "step", "run_id": message.run_id, "index": message.index,
            "commanded_rate_dps": message.commanded_rate_dps,
            "n_samples": message.samples.n_samples,
            "table_rate_mean_dps": summary.get("table_rate_mean_dps"),
            "mean_lsb": {name: stats.get("mean_lsb")
                         for name, stats in summary.get("channels", {}).items()}}


class StationHub:
    """Every connected station of one server, and the live feed of their runs."""

    def __init__(self, session_factory: sessionmaker[Session], *,
                 live_status_interval_s: float = LIVE_STATUS_INTERVAL_S,
                 hello_timeout_s: float = HELLO_TIMEOUT_S) -> None:
        self.session_factory = session_factory
        self.live_status_interval_s = live_status_interval_s
        self.hello_timeout_s = hello_timeout_s
        self._connections: dict[str, _Connection] = {}
        self._runs: OrderedDict[int, _RunLive] = OrderedDict()
        self._subscribers: dict[tuple[str, Any], set[_Subscription]] = {}

    # -- commands --------------------------------------------------------------------------

    def online_stations(self) -> dict[str, dict[str, Any]]:
        """Name -> {active_run_id, status} of every connected station."""
        return {name: {"active_run_id": c.active_run_id, "status": c.status}
                for name, c in self._connections.items()}

    def _connection(self, station_name: str) -> _Connection:
        connection = self._connections.get(station_name)
        if connection is None:
            raise StationOffline(f"station {station_name!r} is offline (no agent connected)")
        return connection

    async def start_run(self, station_name: str, command: Start) -> None:
        """Send `command` to the station; StationOffline / StationBusy if it cannot take it."""
        connection = self._connection(station_name)
        if connection.active_run_id is not None:
            raise StationBusy(f"station {station_name!r} is busy running run "
                              f"{connection.active_run_id}")
        connection.active_run_id = command.run_id  # before the await: no second start slips in
        self._run_live(command.run_id, station_name)
        try:
            await connection.send(command)
        except (WebSocketDisconnect, RuntimeError, OSError) as exc:
            connection.active_run_id = None
            raise StationOffline(f"station {station_name!r} went offline: {exc}") from None

    async def abort_run(self, station_name: str, run_id: int, reason: str) -> None:
        """Ask the station to abort; its run_finished message closes the run."""
        connection = self._connection(station_name)
        try:
            await connection.send(Abort(run_id=run_id, reason=reason[:2000]))
        except (WebSocketDisconnect, RuntimeError, OSError) as exc:
            raise StationOffline(f"station {station_name!r} went offline: {exc}") from None

    async def drop_station(self, station_name: str, reason: str = REVOKED_REASON) -> None:
        """End the station's connection, if any, with 4001 (fatal: the agent exits)."""
        connection = self._connections.pop(station_name, None)
        if connection is None:
            return
        async with connection.send_lock:  # no frame of another task lands after the close
            connection.closed = True
            await self._refuse(connection.websocket, CLOSE_BAD_TOKEN, reason, "bad_token")
        self._publish_online(station_name, False)
        log.info("station %s dropped: %s", station_name, reason)

    # -- one agent connection --------------------------------------------------------------

    async def serve_agent(self, websocket: WebSocket) -> None:
        await websocket.accept()
        connection = await self._handshake(websocket)
        if connection is None:
            return
        try:
            while True:
                frame = await websocket.receive()
                if frame["type"] == "websocket.disconnect":
                    return
                if not await self._handle(connection, frame.get("text") or frame.get("bytes")):
                    return
        except WebSocketDisconnect:
            return
        finally:
            if self._connections.get(connection.station) is connection:
                del self._connections[connection.station]
                self._publish_online(connection.station, False)

    async def _refuse(self, websocket: WebSocket, code: int, reason: str, error: str) -> None:
        try:
            await websocket.send_text(refusal(error, reason).to_json())
            await websocket.close(code, reason[:120])
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass

    async def _handshake(self, websocket: WebSocket) -> _Connection | None:
        try:
            frame = await asyncio.wait_for(websocket.receive(), self.hello_timeout_s)
        except TimeoutError:
            await self._refuse(websocket, CLOSE_BAD_HELLO,
                               f"no hello within {self.hello_timeout_s:g} s", "bad_hello")
            return None
        if frame["type"] == "websocket.disconnect":
            return None
        try:
            hello = parse_agent_message(frame.get("text") or frame.get("bytes") or b"")
        except ProtocolError as exc:
            await self._refuse(websocket, CLOSE_BAD_HELLO, f"expected a hello: {exc}",
                               "bad_hello")
            return None
        if not isinstance(hello, Hello):
            await self._refuse(websocket, CLOSE_BAD_HELLO,
                               f"expected a hello first, got {hello.type!r}", "bad_hello")
            return None
        if hello.protocol_version != PROTOCOL_VERSION:
            await self._refuse(websocket, CLOSE_BAD_VERSION,
                               f"protocol version {hello.protocol_version} is not spoken here; "
                               f"this server speaks {PROTOCOL_VERSION}", "bad_version")
            return None
        station = await anyio.to_thread.run_sync(ingest.authenticate, self.session_factory,
                                                 hello.token)
        if station is None:
            await self._refuse(websocket, CLOSE_BAD_TOKEN, "unknown or revoked station token",
                               "bad_token")
            return None
        if hello.station_name not in (None, station):
            await self._refuse(websocket, CLOSE_BAD_TOKEN,
                               f"this token belongs to station {station!r}, "
                               f"not {hello.station_name!r}", "bad_token")
            return None
        previous = self._connections.get(station)
        connection = _Connection(station, websocket, active_run_id=hello.active_run_id)
        self._connections[station] = connection
        if previous is not None:
            await self._refuse(previous.websocket, CLOSE_REPLACED,
                               "another connection authenticated with this station's token",
                               "replaced")
        await connection.send(Welcome(station=station))
        if hello.active_run_id is not None:
            self._run_live(hello.active_run_id, station)
        self._publish_online(station, True)
        log.info("station %s online (%d unacknowledged runs held)", station, len(hello.pending))
        return connection

    async def _handle(self, connection: _Connection, frame: str | bytes | None) -> bool:
        """Handle one frame; False when the connection must end."""
        try:
            message = parse_agent_message(frame if frame is not None else b"")
        except ProtocolError as exc:
            await connection.send(refusal(exc.code, f"refused: {exc}", exc.run_id, exc.index))
            return True
        if isinstance(message, Status):
            self._on_status(connection, message)
        elif isinstance(message, (RunStarted, StepMessage, RunFinished)):
            return await self._store(connection, message)
        elif isinstance(message, AgentError):
            log.warning("station %s reports: %s", connection.station, message.message)
        else:
            await connection.send(refusal("unexpected_hello", "refused: a hello is only the "
                                                              "first message of a connection"))
        return True

    async def _store(self, connection: _Connection,
                     message: RunStarted | StepMessage | RunFinished) -> bool:
        subject = ack_subject(message)
        try:
            stored = await anyio.to_thread.run_sync(ingest.store, self.session_factory,
                                                    connection.station, message)
        except ServiceError as exc:
            await connection.send(refusal(
                getattr(exc, "code", "refused"),
                f"run {message.run_id} {message.type} {subject}: refused: {exc.message}",
                message.run_id, subject))
            return True
        except ingest.StationRevoked:
            await self.drop_station(connection.station)
            return False
        except (SQLAlchemyError, OSError) as exc:
            # The database or its disk failed: a resend may get past it, so the agent keeps the
            # message, reconnects with backoff and resends.
            log.exception("storing run %s %s %s from station %s failed", message.run_id,
                          message.type, subject, connection.station)
            await self._refuse(connection.websocket, CLOSE_STORAGE_FAILED,
                               f"storage failed ({exc.__class__.__name__}); resend later",
                               "storage_failed")
            return False
        except Exception as exc:  # noqa: BLE001 - a fault of ours with this message
            # Resending the same message would fail the same way; closing would block every
            # later message of the station behind it. Refuse it (kept on the lab PC's disk for
            # a person) and go on with the rest.
            log.exception("run %s %s %s from station %s could not be handled", message.run_id,
                          message.type, subject, connection.station)
            await connection.send(refusal(
                "internal", f"run {message.run_id} {message.type} {subject}: refused: "
                            f"{exc.__class__.__name__}: {exc}", message.run_id, subject))
            return True
        await connection.send(Ack(run_id=message.run_id, index=subject))
        if stored.changed:
            try:
                self._on_stored(connection, message, stored)
            except Exception:  # noqa: BLE001 - the live view is a view; the station's link is not
                # Stored and acknowledged already: a fault in the feed to pages must not end
                # the station's connection (it would reconnect, resend, and fail again).
                log.exception("live feed of run %s %s %s failed", message.run_id,
                              message.type, subject)
        return True

    # -- the live feed ---------------------------------------------------------------------

    def _run_live(self, run_id: int, station: str) -> _RunLive:
        live = self._runs.get(run_id)
        if live is None:
            live = self._runs[run_id] = _RunLive(run_id, station)
            while len(self._runs) > RECENT_RUNS_KEPT:
                self._runs.popitem(last=False)
        return live

    def _on_status(self, connection: _Connection, message: Status) -> None:
        status = message.model_dump(exclude={"type"})
        connection.status = status
        event = {"type": "status", "station": connection.station, **status}
        self._publish(("station", connection.station), event)
        if message.run_id is not None:
            live = self._run_live(message.run_id, connection.station)
            if live.station == connection.station and live.final is None:
                live.status = status
                self._publish(("run", message.run_id), event)

    def _on_stored(self, connection: _Connection, message: RunStarted | StepMessage | RunFinished,
                   stored: ingest.Stored) -> None:
        live = self._run_live(message.run_id, connection.station)
        if isinstance(message, RunStarted):
            event = {"type": "run_started", "run_id": message.run_id,
                     "station": connection.station}
        elif isinstance(message, StepMessage):
            event = _step_event(message, stored.step_summary or {})
            live.steps.append(event)
        else:
            event = live.final = {"type": "final", "run_id": message.run_id,
                                  "station": connection.station, "outcome": message.outcome,
                                  "reason": message.reason, "steps_total": message.steps_total}
            if connection.active_run_id == message.run_id:
                connection.active_run_id = None
        self._publish(("station", connection.station), event)
        self._publish(("run", message.run_id), event)

    def _publish_online(self, station: str, online: bool) -> None:
        self._publish(("station", station), {"type": "station", "station": station,
                                             "online": online})

    def _publish(self, topic: tuple[str, Any], event: dict[str, Any]) -> None:
        for subscription in self._subscribers.get(topic, ()):
            subscription.push(event)

    def _snapshot(self, topic: tuple[str, Any]) -> dict[str, Any]:
        kind, key = topic
        if kind == "station":
            connection = self._connections.get(key)
            return {"type": "snapshot", "station": key, "online": connection is not None,
                    "active_run_id": connection.active_run_id if connection else None,
                    "status": connection.status if connection else None}
        live = self._runs.get(key)
        return {"type": "snapshot", "run_id": key, "station": live.station if live else None,
                "status": live.status if live else None,
                "steps": list(live.steps) if live else [],
                "final": live.final if live else None}

    async def subscribe(self, *, run_id: int | None = None,
                        station: str | None = None) -> AsyncIterator[dict[str, Any]]:
        """Live events of one run or one station: a snapshot first, then deltas.

        A run's feed ends after its `final` event (sent at once to a late subscriber of a
        recently finished run); a station's feed goes on. A run this server has not seen
        since it started (older, or before a restart) gets an empty snapshot: read the
        database for it. A watcher too far behind gets `{"type": "overflow"}` and the end.
        """
        topic = _topic(run_id, station)
        subscription = _Subscription()
        self._subscribers.setdefault(topic, set()).add(subscription)
        try:
            snapshot = self._snapshot(topic)
            yield snapshot
            if snapshot.get("final"):
                yield snapshot["final"]
                return
            last_status_s = -math.inf
            while True:
                while not subscription.events and not subscription.overflowed:
                    subscription.wake.clear()
                    await subscription.wake.wait()
                if subscription.overflowed:
                    yield {"type": "overflow"}
                    return
                if subscription.events[0]["type"] == "status":
                    wait_s = last_status_s + self.live_status_interval_s - time.monotonic()
                    if wait_s > 0:
                        await asyncio.sleep(wait_s)  # a newer status may replace it meanwhile
                    last_status_s = time.monotonic()
                event = subscription.events.popleft()
                yield event
                if topic[0] == "run" and event["type"] == "final":
                    return
        finally:
            subscribers = self._subscribers.get(topic)
            if subscribers is not None:
                subscribers.discard(subscription)
                if not subscribers:
                    del self._subscribers[topic]
