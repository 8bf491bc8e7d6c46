"""Who is connected, and the commands a station can be sent: start, abort, drop.

`StationConnections` holds one `Connection` per online station (the agent gateway adds and
removes them). `start_run` / `abort_run` raise StationOffline or StationBusy when the station
cannot take the command; `drop` ends a revoked station's connection with 4001 "station
revoked" (fatal: the agent exits).
"""
from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from starlette.websockets import WebSocket, WebSocketDisconnect

from app.contracts.protocol import (
    CLOSE_BAD_TOKEN,
    Abort,
    Ack,
    ServerError,
    Start,
    Welcome,
    refusal,
)

log = logging.getLogger(__name__)

REVOKED_REASON = "station revoked"


class StationOffline(Exception):
    """The station has no agent connected."""


class StationBusy(Exception):
    """The station is already running a run."""


@dataclass
class Connection:
    station: str
    websocket: WebSocket
    send_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    active_run_id: int | None = None
    status: dict[str, Any] | None = None
    closed: bool = False  # by the server (drop): later sends have no one to reach

    async def send(self, message: Welcome | Start | Abort | Ack | ServerError) -> None:
        async with self.send_lock:
            if not self.closed:
                await self.websocket.send_text(message.to_json())


async def refuse(websocket: WebSocket, code: int, reason: str, error: str) -> None:
    """Send an error frame (`error`, a code of ERROR_CODES) naming `reason`, then close with
    `code`; a peer already gone is fine."""
    try:
        await websocket.send_text(refusal(error, reason).to_json())
        await websocket.close(code, reason[:120])
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass


class StationConnections:
    """Every station connected to this server process, and the commands sent to them.

    `on_run_commanded(run_id, station)` and `on_offline(station)` tell the live feed."""

    def __init__(self, on_run_commanded: Callable[[int, str], object],
                 on_offline: Callable[[str], None]) -> None:
        self._connections: dict[str, Connection] = {}
        self._on_run_commanded = on_run_commanded
        self._on_offline = on_offline

    def get(self, station: str) -> Connection | None:
        return self._connections.get(station)

    def add(self, connection: Connection) -> Connection | None:
        """Register `connection`; the one it replaces, if any."""
        previous = self._connections.get(connection.station)
        self._connections[connection.station] = connection
        return previous

    def remove(self, connection: Connection) -> None:
        """Forget `connection` if it is still the station's (not replaced or dropped)."""
        if self._connections.get(connection.station) is connection:
            del self._connections[connection.station]
            self._on_offline(connection.station)

    def online(self) -> dict[str, dict[str, Any]]:
        """Name -> {active_run_id, status} of every connected station."""
        return {name: {"active_run_id": c.active_run_id, "status": c.status}
                for name, c in self._connections.items()}

    def _connection(self, station: str) -> Connection:
        connection = self._connections.get(station)
        if connection is None:
            raise StationOffline(f"station {station!r} is offline (no agent connected)")
        return connection

    async def start_run(self, station: str, command: Start) -> None:
        """Send `command` to the station; StationOffline / StationBusy if it cannot take it."""
        connection = self._connection(station)
        if connection.active_run_id is not None:
            raise StationBusy(f"station {station!r} is busy running run "
                              f"{connection.active_run_id}")
        connection.active_run_id = command.run_id  # before the await: no second start slips in
        self._on_run_commanded(command.run_id, station)
        try:
            await connection.send(command)
        except (WebSocketDisconnect, RuntimeError, OSError) as exc:
            connection.active_run_id = None
            raise StationOffline(f"station {station!r} went offline: {exc}") from None

    async def abort_run(self, station: str, run_id: int, reason: str) -> None:
        """Ask the station to abort; its run_finished message closes the run."""
        connection = self._connection(station)
        try:
            await connection.send(Abort(run_id=run_id, reason=reason[:2000]))
        except (WebSocketDisconnect, RuntimeError, OSError) as exc:
            raise StationOffline(f"station {station!r} went offline: {exc}") from None

    async def drop(self, station: str, reason: str = REVOKED_REASON) -> None:
        """End the station's connection, if any, with 4001 (fatal: the agent exits)."""
        connection = self._connections.pop(station, None)
        if connection is None:
            return
        async with connection.send_lock:  # no frame of another task lands after the close
            connection.closed = True
            await refuse(connection.websocket, CLOSE_BAD_TOKEN, reason, "bad_token")
        self._on_offline(station)
        log.info("station %s dropped: %s", station, reason)
