"""The server's side of one agent connection (docs/agent-protocol.md).

The hello is authenticated with the station token, then every run_started / step /
run_finished is stored through `ingest` in a worker thread (steps of all stations in groups,
app/services/group_commit.py) and acknowledged only after its commit. Up to STEPS_IN_FLIGHT
steps of one connection are stored at once, so that a station's backlog fills a group instead
of waiting a commit per step; a run_started or run_finished waits until every step read before
it is stored (its run's analysis sees them all). A resend of something
already stored is acknowledged again without storing it twice. A refused message gets an
`error` naming it and no ack; a storage failure (the database or its disk) closes the
connection (1011) so the agent reconnects with backoff and resends. A station revoked
elsewhere (another process) is dropped at its next stored message. What was stored or
reported is passed to the live feed.
"""
from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Coroutine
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
    Ack,
    AgentError,
    Hello,
    ProtocolError,
    RunFinished,
    RunStarted,
    Status,
    StepMessage,
    Welcome,
    ack_subject,
    parse_agent_message,
    refusal,
)
from app.services import ServiceError, ingest
from app.services.group_commit import StepCommitter
from app.services.live_feed import LiveFeed
from app.services.metrics import ServerMetrics
from app.services.station_commands import Connection, StationConnections, refuse

log = logging.getLogger(__name__)

HELLO_TIMEOUT_S = 10.0
# Steps of one connection being stored at once. Reading stops while this many are, so a
# station's backlog is held back by TCP rather than in the server's memory (8 x ~60 kB).
STEPS_IN_FLIGHT = 8


class _StepsInFlight:
    """One connection's steps being stored, each a task that stores and answers its step.
    `ended` is set once one of them ended the connection (storage failed, station revoked)."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.tasks: set[asyncio.Task[bool]] = set()
        self.ended = False

    async def room(self) -> None:
        """Wait until fewer than `limit` steps are being stored."""
        while len(self.tasks) >= self.limit:
            await asyncio.wait(set(self.tasks), return_when=asyncio.FIRST_COMPLETED)

    def start(self, store: Coroutine[Any, Any, bool]) -> None:
        task = asyncio.create_task(store)
        self.tasks.add(task)
        task.add_done_callback(self._done)

    def _done(self, task: asyncio.Task[bool]) -> None:
        self.tasks.discard(task)
        if task.cancelled() or task.exception() is not None or not task.result():
            self.ended = True
            if not task.cancelled() and task.exception() is not None:
                log.error("storing a step failed", exc_info=task.exception())

    async def drain(self) -> None:
        """Wait until every step added so far is stored and answered."""
        if self.tasks:
            await asyncio.wait(set(self.tasks))


class AgentGateway:
    """Runs agent connections: handshake, then store-and-ack every reliable message."""

    def __init__(self, session_factory: sessionmaker[Session], connections: StationConnections,
                 feed: LiveFeed, metrics: ServerMetrics, *,
                 hello_timeout_s: float = HELLO_TIMEOUT_S) -> None:
        self.session_factory = session_factory
        self.metrics = metrics
        self.connections = connections
        self.feed = feed
        self.hello_timeout_s = hello_timeout_s
        self.steps = StepCommitter(session_factory)

    async def serve(self, websocket: WebSocket) -> None:
        await websocket.accept()
        connection = await self._handshake(websocket)
        if connection is None:
            return
        steps = _StepsInFlight(STEPS_IN_FLIGHT)
        try:
            while not steps.ended:
                frame = await websocket.receive()
                if frame["type"] == "websocket.disconnect":
                    return
                if not await self._handle(connection, steps,
                                          frame.get("text") or frame.get("bytes")):
                    return
        except WebSocketDisconnect:
            return
        finally:
            await steps.drain()  # their commits land (and are answered, if the peer is there)
            self.connections.remove(connection)

    async def _hello(self, websocket: WebSocket) -> Hello | None:
        """The connection's hello, or None once refused (or gone)."""
        try:
            frame = await asyncio.wait_for(websocket.receive(), self.hello_timeout_s)
        except TimeoutError:
            await refuse(websocket, CLOSE_BAD_HELLO, f"no hello within {self.hello_timeout_s:g} s",
                         "bad_hello")
            return None
        if frame["type"] == "websocket.disconnect":
            return None
        try:
            hello = parse_agent_message(frame.get("text") or frame.get("bytes") or b"")
        except ProtocolError as exc:
            await refuse(websocket, CLOSE_BAD_HELLO, f"expected a hello: {exc}", "bad_hello")
            return None
        if not isinstance(hello, Hello):
            await refuse(websocket, CLOSE_BAD_HELLO,
                         f"expected a hello first, got {hello.type!r}", "bad_hello")
            return None
        if hello.protocol_version != PROTOCOL_VERSION:
            await refuse(websocket, CLOSE_BAD_VERSION,
                         f"protocol version {hello.protocol_version} is not spoken here; "
                         f"this server speaks {PROTOCOL_VERSION}", "bad_version")
            return None
        return hello

    async def _handshake(self, websocket: WebSocket) -> Connection | None:
        hello = await self._hello(websocket)
        if hello is None:
            return None
        station = await anyio.to_thread.run_sync(ingest.authenticate, self.session_factory,
                                                 hello.token)
        if station is None:
            await refuse(websocket, CLOSE_BAD_TOKEN, "unknown or revoked station token",
                         "bad_token")
            return None
        if hello.station_name not in (None, station):
            await refuse(websocket, CLOSE_BAD_TOKEN,
                         f"this token belongs to station {station!r}, not {hello.station_name!r}",
                         "bad_token")
            return None
        connection = Connection(station, websocket, active_run_id=hello.active_run_id)
        previous = self.connections.add(connection)
        if previous is not None:
            await refuse(previous.websocket, CLOSE_REPLACED,
                         "another connection authenticated with this station's token", "replaced")
        await connection.send(Welcome(station=station))
        if hello.active_run_id is not None:
            self.feed.run_live(hello.active_run_id, station)
        self.feed.on_online(station, True)
        log.info("station %s online (%d unacknowledged runs held)", station, len(hello.pending))
        return connection

    async def _handle(self, connection: Connection, steps: _StepsInFlight,
                      frame: str | bytes | None) -> bool:
        """Handle one frame; False when the connection must end."""
        try:
            message = parse_agent_message(frame if frame is not None else b"")
        except ProtocolError as exc:
            await connection.send(refusal(exc.code, f"refused: {exc}", exc.run_id, exc.index))
            return True
        if isinstance(message, Status):
            connection.status = self.feed.on_status(connection.station, message)
        elif isinstance(message, StepMessage):
            await steps.room()
            if steps.ended:
                return False
            steps.start(self._store_step(connection, message))
        elif isinstance(message, (RunStarted, RunFinished)):
            await steps.drain()
            return not steps.ended and await self._store(connection, message)
        elif isinstance(message, AgentError):
            log.warning("station %s reports: %s", connection.station, message.message)
        else:
            await connection.send(refusal("unexpected_hello", "refused: a hello is only the "
                                                              "first message of a connection"))
        return True

    def _count(self, message: RunStarted | StepMessage | RunFinished, stored: ingest.Stored,
               ack_s: float) -> None:
        if isinstance(message, StepMessage):
            self.metrics.step_ack_seconds.observe(ack_s)
            if stored.changed:
                self.metrics.steps_ingested.inc()
        elif isinstance(message, RunFinished) and stored.changed:
            self.metrics.runs_finished.labels(outcome=message.outcome).inc()

    async def _store_step(self, connection: Connection, message: StepMessage) -> bool:
        try:
            return await self._store(connection, message)
        except (WebSocketDisconnect, RuntimeError, OSError):
            return False  # the peer left before its answer: it resends, and gets an ack then

    async def _store(self, connection: Connection,
                     message: RunStarted | StepMessage | RunFinished) -> bool:
        subject = ack_subject(message)
        received_s = time.perf_counter()
        try:
            if isinstance(message, StepMessage):  # many per second: committed in groups
                stored = await self.steps.store(connection.station, message)
            else:  # a run's start and end, on their own (the end may run the analysis)
                stored = await anyio.to_thread.run_sync(ingest.store, self.session_factory,
                                                        connection.station, message)
        except ServiceError as exc:
            await connection.send(refusal(
                getattr(exc, "code", "refused"),
                f"run {message.run_id} {message.type} {subject}: refused: {exc.message}",
                message.run_id, subject))
            return True
        except ingest.StationRevoked:
            await self.connections.drop(connection.station)
            return False
        except (SQLAlchemyError, OSError) as exc:
            # The database or its disk failed: a resend may get past it, so the agent keeps the
            # message, reconnects with backoff and resends.
            log.exception("storing run %s %s %s from station %s failed", message.run_id,
                          message.type, subject, connection.station)
            await refuse(connection.websocket, CLOSE_STORAGE_FAILED,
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
        self._count(message, stored, time.perf_counter() - received_s)
        if stored.changed:
            if isinstance(message, RunFinished) and connection.active_run_id == message.run_id:
                connection.active_run_id = None
            try:
                self.feed.on_stored(connection.station, message, stored.step_summary)
            except Exception:  # noqa: BLE001 - the live view is a view; the station's link is not
                # Stored and acknowledged already: a fault in the feed to pages must not end
                # the station's connection (it would reconnect, resend, and fail again).
                log.exception("live feed of run %s %s %s failed", message.run_id,
                              message.type, subject)
        return True
