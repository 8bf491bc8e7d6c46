"""The station hub: one server's rooms of the agent link, put together.

- `station_commands`: who is connected; start, abort and drop a station (StationOffline,
  StationBusy);
- `agent_gateway`: one agent connection, its handshake and store-then-ack;
- `live_feed` on `hub_bus`: typed events (`hub_events`) for the pages' live streams;
- on PostgreSQL, `replication`: the replicas' feeds and commands joined by LISTEN/NOTIFY, so a
  run started on any replica reaches its station wherever it is connected and every replica's
  pages see every station.
Routes reach the hub through the `HubDep` dependency (app/deps.py).
"""
from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any

from sqlalchemy.orm import Session, sessionmaker
from starlette.websockets import WebSocket

from app.contracts.protocol import Abort, Start
from app.services import hub_events
from app.services.agent_gateway import HELLO_TIMEOUT_S, AgentGateway
from app.services.hub_events import BusEvent, HubEvent
from app.services.live_feed import LIVE_STATUS_INTERVAL_S, LiveFeed
from app.services.metrics import ServerMetrics
from app.services.replication import Replication
from app.services.station_commands import (
    REVOKED_REASON,
    StationBusy,
    StationConnections,
    StationOffline,
)

__all__ = ["StationBusy", "StationHub", "StationOffline"]
_ERRORS: dict[str, type[Exception]] = {"offline": StationOffline, "busy": StationBusy}


class StationHub:
    """Every connected station of one server, and the live feed of their runs."""

    def __init__(self, session_factory: sessionmaker[Session], *,
                 metrics: ServerMetrics | None = None, replicas_url: str = "",
                 live_status_interval_s: float = LIVE_STATUS_INTERVAL_S,
                 hello_timeout_s: float = HELLO_TIMEOUT_S) -> None:
        self.feed = LiveFeed(self._station_state, live_status_interval_s=live_status_interval_s)
        self.connections = StationConnections(
            on_run_commanded=lambda run_id, station: self.feed.run_live(run_id, station),
            on_offline=lambda station: self.feed.on_online(station, False))
        self.metrics = metrics or ServerMetrics()
        self.metrics.observe(lambda: len(self.connections.online()),
                             self.feed.bus.subscriber_count)
        self.gateway = AgentGateway(session_factory, self.connections, self.feed, self.metrics,
                                    hello_timeout_s=hello_timeout_s)
        self.replication: Replication | None = None
        if replicas_url.startswith("postgresql"):  # join the replicas on it
            self.replication = Replication(replicas_url, on_event=self.feed.receive,
                                           on_command=self._on_command,
                                           stations=self.connections.online)
            self.feed.relay = self._relay

    async def start(self) -> None:
        if self.replication is not None:
            await self.replication.start()

    async def stop(self) -> None:
        if self.replication is not None:
            await self.replication.stop()

    def _relay(self, event: BusEvent) -> None:
        assert self.replication is not None
        asyncio.ensure_future(self.replication.send("event", {"event": hub_events.to_dict(event)}))

    def _remote(self) -> dict[str, dict[str, Any]]:
        return self.replication.remote_stations() if self.replication is not None else {}

    def _station_state(self, station: str) -> tuple[bool, int | None, Any]:
        state = self.online_stations().get(station)
        if state is None:
            return False, None, None
        return True, state["active_run_id"], state["status"]

    def online_stations(self) -> dict[str, dict[str, Any]]:
        """Name -> {active_run_id, status} of every connected station (on any replica)."""
        return {**self._remote(), **self.connections.online()}

    async def _elsewhere(self, station: str, body: dict[str, Any]) -> None:
        """Send a command through the replica holding `station`; raise what it raised."""
        if self.replication is None or station not in self._remote():
            raise StationOffline(f"station {station!r} is offline (no agent connected)")
        try:
            error = await self.replication.command({"station": station, **body})
        except TimeoutError:
            raise StationOffline(f"station {station!r}: its server replica did not answer") \
                from None
        if error is not None:
            raise _ERRORS.get(error["kind"], StationOffline)(error["message"])

    async def _on_command(self, body: dict[str, Any]) -> dict[str, Any] | None:
        """Another replica's command for a station held here."""
        station = body["station"]
        try:
            if body["op"] == "start":
                await self.connections.start_run(station, Start.model_validate(body["command"]))
            elif body["op"] == "abort":
                abort = Abort.model_validate(body["command"])
                await self.connections.abort_run(station, abort.run_id, abort.reason)
            else:
                await self.connections.drop(station, body["reason"])
        except (StationOffline, StationBusy) as exc:
            return {"kind": "busy" if isinstance(exc, StationBusy) else "offline",
                    "message": str(exc)}
        return None

    async def start_run(self, station_name: str, command: Start) -> None:
        if self.connections.get(station_name) is None:
            await self._elsewhere(station_name, {"op": "start",
                                                 "command": command.model_dump(mode="json")})
            return
        await self.connections.start_run(station_name, command)

    async def abort_run(self, station_name: str, run_id: int, reason: str) -> None:
        if self.connections.get(station_name) is None:
            abort = Abort(run_id=run_id, reason=reason[:2000])
            await self._elsewhere(station_name, {"op": "abort",
                                                 "command": abort.model_dump(mode="json")})
            return
        await self.connections.abort_run(station_name, run_id, reason)

    async def drop_station(self, station_name: str, reason: str = REVOKED_REASON) -> None:
        if self.connections.get(station_name) is None and station_name in self._remote():
            try:
                await self._elsewhere(station_name, {"op": "drop", "reason": reason})
            except StationOffline:
                pass  # gone already; its next message is refused anyway (revoked)
            return
        await self.connections.drop(station_name, reason)

    async def serve_agent(self, websocket: WebSocket) -> None:
        await self.gateway.serve(websocket)

    def subscribe(self, *, run_id: int | None = None,
                  station: str | None = None) -> AsyncIterator[HubEvent]:
        return self.feed.subscribe(run_id=run_id, station=station)
