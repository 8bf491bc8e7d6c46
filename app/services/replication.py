"""Replicas on one PostgreSQL: their live feeds and station commands joined by LISTEN/NOTIFY.

Every replica LISTENs on CHANNEL and NOTIFYs there (JSON, tagged with its replica id):
- "event": a live-feed event it published (app/services/hub_events.py), delivered by the
  others to their own watchers, so a live page on any replica sees every station and step;
- "presence": every PRESENCE_INTERVAL_S, the stations connected to it and their active runs
  (their statuses come with the status events); a replica that stopped announcing
  (SIGKILLed, say) is forgotten after PRESENCE_TTL_S;
- "command" / "reply": start, abort or drop a station connected to another replica; the
  replica holding the station sends it and replies with the outcome (StationOffline or
  StationBusy come back as such); no reply within COMMAND_TIMEOUT_S is StationOffline.
A NOTIFY is sent only after the transaction that stored what it reports (the ack's commit).
Payloads stay far below PostgreSQL's 8000-byte limit: steps travel as their summaries.
"""
from __future__ import annotations

import asyncio
import json
import logging
import time
import uuid
from collections.abc import Awaitable, Callable
from typing import Any

import psycopg

log = logging.getLogger(__name__)

CHANNEL = "wimucal_live"
PRESENCE_INTERVAL_S = 1.0
PRESENCE_TTL_S = 4.0
COMMAND_TIMEOUT_S = 5.0
RECONNECT_S = 1.0


def libpq_url(database_url: str) -> str:
    """The libpq form of an SQLAlchemy URL (postgresql+psycopg:// -> postgresql://)."""
    return "postgresql://" + database_url.split("://", 1)[1]


class Replication:
    """This replica's side of the channel. `on_event(data)`, `on_command(data)` (returns the
    reply's error, or None) and `stations()` (what this replica holds) are the hub's."""

    def __init__(self, database_url: str, *, on_event: Callable[[dict[str, Any]], None],
                 on_command: Callable[[dict[str, Any]], Awaitable[dict[str, Any] | None]],
                 stations: Callable[[], dict[str, dict[str, Any]]]) -> None:
        self.conninfo = libpq_url(database_url)
        self.replica_id = uuid.uuid4().hex
        self._on_event, self._on_command, self._stations = on_event, on_command, stations
        self._remote: dict[str, tuple[float, dict[str, int | None]]] = {}
        self._statuses: dict[str, dict[str, Any]] = {}  # the latest status event per station
        self._replies: dict[str, asyncio.Future[dict[str, Any] | None]] = {}
        self._sender: psycopg.AsyncConnection[Any] | None = None
        self._send_lock = asyncio.Lock()
        self._tasks: list[asyncio.Task[None]] = []

    async def start(self) -> None:
        self._tasks = [asyncio.create_task(self._listen()), asyncio.create_task(self._announce())]

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._sender is not None:
            await self._sender.close()

    def remote_stations(self) -> dict[str, dict[str, Any]]:
        """Stations held by the other replicas that announced themselves lately."""
        now_s = time.monotonic()
        merged: dict[str, dict[str, Any]] = {}
        for seen_s, stations in self._remote.values():
            if now_s - seen_s < PRESENCE_TTL_S:
                merged.update({name: {"active_run_id": run_id,
                                      "status": self._statuses.get(name)}
                               for name, run_id in stations.items()})
        return merged

    async def send(self, kind: str, body: dict[str, Any]) -> None:
        """NOTIFY the others; a failure is logged (the live view is a view) and retried on
        the next send with a new connection."""
        payload = json.dumps({"kind": kind, "origin": self.replica_id, **body})
        async with self._send_lock:
            try:
                if self._sender is None or self._sender.closed:
                    self._sender = await psycopg.AsyncConnection.connect(self.conninfo,
                                                                         autocommit=True)
                await self._sender.execute("SELECT pg_notify(%s, %s)", (CHANNEL, payload))
            except psycopg.Error:
                log.exception("NOTIFY %s to the other replicas failed", kind)
                self._sender = None

    async def command(self, body: dict[str, Any]) -> dict[str, Any] | None:
        """Ask the replica holding body["station"]; its reply's error, or None when done.
        TimeoutError when no replica answers."""
        request_id = uuid.uuid4().hex
        future: asyncio.Future[dict[str, Any] | None] = \
            asyncio.get_running_loop().create_future()
        self._replies[request_id] = future
        try:
            await self.send("command", {**body, "request_id": request_id})
            return await asyncio.wait_for(future, COMMAND_TIMEOUT_S)
        finally:
            self._replies.pop(request_id, None)

    async def _announce(self) -> None:
        while True:
            await self.send("presence", {"stations": {
                name: state["active_run_id"] for name, state in self._stations().items()}})
            await asyncio.sleep(PRESENCE_INTERVAL_S)

    async def _listen(self) -> None:
        while True:
            try:
                async with await psycopg.AsyncConnection.connect(self.conninfo,
                                                                 autocommit=True) as conn:
                    await conn.execute(f"LISTEN {CHANNEL}")
                    async for notify in conn.notifies():
                        await self._dispatch(json.loads(notify.payload))
            except psycopg.Error:
                log.exception("LISTEN %s lost; reconnecting", CHANNEL)
                await asyncio.sleep(RECONNECT_S)

    async def _dispatch(self, message: dict[str, Any]) -> None:
        origin = message.pop("origin")
        if origin == self.replica_id:
            return
        kind = message.pop("kind")
        if kind == "presence":
            self._remote[origin] = (time.monotonic(), message["stations"])
        elif kind == "event":
            event = message["event"]
            if event["type"] == "status":
                self._statuses[event["station"]] = event["status"]
            self._on_event(event)
        elif kind == "command":
            if message["station"] in self._stations():
                asyncio.create_task(self._answer(message))
        elif kind == "reply":
            future = self._replies.get(message["request_id"])
            if future is not None and not future.done():
                future.set_result(message.get("error"))

    async def _answer(self, message: dict[str, Any]) -> None:
        error = await self._on_command(message)
        await self.send("reply", {"request_id": message["request_id"], "error": error})
