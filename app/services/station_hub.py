"""The station hub: one server's rooms of the agent link, put together.

- `station_commands`: who is connected; start, abort and drop a station (StationOffline,
  StationBusy);
- `agent_gateway`: one agent connection, its handshake and store-then-ack;
- `live_feed` on `hub_bus`: typed events (`hub_events`) for the pages' live streams.
Routes reach the hub through the `HubDep` dependency (app/deps.py).
"""
from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Any

from sqlalchemy.orm import Session, sessionmaker
from starlette.websockets import WebSocket

from app.contracts.protocol import Start
from app.services.agent_gateway import HELLO_TIMEOUT_S, AgentGateway
from app.services.hub_events import HubEvent
from app.services.live_feed import LIVE_STATUS_INTERVAL_S, LiveFeed
from app.services.metrics import ServerMetrics
from app.services.station_commands import (
    REVOKED_REASON,
    StationBusy,
    StationConnections,
    StationOffline,
)

__all__ = ["StationBusy", "StationHub", "StationOffline"]


class StationHub:
    """Every connected station of one server, and the live feed of their runs."""

    def __init__(self, session_factory: sessionmaker[Session], *,
                 metrics: ServerMetrics | None = None,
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

    def _station_state(self, station: str) -> tuple[bool, int | None, Any]:
        connection = self.connections.get(station)
        if connection is None:
            return False, None, None
        return True, connection.active_run_id, connection.status

    def online_stations(self) -> dict[str, dict[str, Any]]:
        """Name -> {active_run_id, status} of every connected station."""
        return self.connections.online()

    async def start_run(self, station_name: str, command: Start) -> None:
        await self.connections.start_run(station_name, command)

    async def abort_run(self, station_name: str, run_id: int, reason: str) -> None:
        await self.connections.abort_run(station_name, run_id, reason)

    async def drop_station(self, station_name: str, reason: str = REVOKED_REASON) -> None:
        await self.connections.drop(station_name, reason)

    async def serve_agent(self, websocket: WebSocket) -> None:
        await self.gateway.serve(websocket)

    def subscribe(self, *, run_id: int | None = None,
                  station: str | None = None) -> AsyncIterator[HubEvent]:
        return self.feed.subscribe(run_id=run_id, station=station)
