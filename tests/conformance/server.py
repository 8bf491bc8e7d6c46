"""The server side of the protocol, scripted, for the agent conformance suite: a `websockets`
server on loopback that records every frame, acks or refuses as told, and drops on demand."""
from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field

from websockets.exceptions import ConnectionClosed
from websockets.sync.server import ServerConnection, serve

from app.contracts.protocol import (
    Ack,
    ProtocolError,
    Start,
    Status,
    Welcome,
    ack_subject,
    parse_agent_message,
    refusal,
)


@dataclass
class Connection:
    hello: dict                                    # the raw JSON of its hello
    reliable: list = field(default_factory=list)   # run_started / step / run_finished, in order
    bad: list[str] = field(default_factory=list)   # frames that do not follow the protocol
    ws: ServerConnection | None = None


class ScriptedServer:
    def __init__(self, station: str = "conformance-1") -> None:
        self.station = station
        self.connections: list[Connection] = []
        self.acking = False
        self.refusals: dict[tuple, str] = {}   # (run_id, ack index) -> error code
        self.start: Start | None = None        # sent once, to the first connection
        self._lock = threading.Lock()
        self._server = serve(self._handle, "127.0.0.1", 0, max_size=None)
        self.port = self._server.socket.getsockname()[1]
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/agent/ws"

    def _handle(self, ws: ServerConnection) -> None:
        connection = Connection(hello=json.loads(ws.recv()), ws=ws)
        with self._lock:
            self.connections.append(connection)
            first = len(self.connections) == 1
        ws.send(Welcome(station=self.station).to_json())
        if first and self.start is not None:
            ws.send(self.start.to_json())
        try:
            for frame in ws:
                try:
                    message = parse_agent_message(frame)
                except ProtocolError as exc:
                    connection.bad.append(f"{exc}: {str(frame)[:200]}")
                    continue
                if isinstance(message, Status) or message.type in ("hello", "error"):
                    continue
                connection.reliable.append(message)
                key = (message.run_id, ack_subject(message))
                if key in self.refusals:
                    ws.send(refusal(self.refusals[key], "refused by the conformance suite",
                                    *key).to_json())
                elif self.acking:
                    ws.send(Ack(run_id=key[0], index=key[1]).to_json())
        except ConnectionClosed:
            pass

    def wait_for(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"the agent did not {what} within {timeout_s:g} s")
            time.sleep(0.02)

    def drop(self) -> None:
        """Close the newest connection (1012, a server restart): the agent must come back."""
        ws = self.connections[-1].ws
        assert ws is not None
        ws.close(1012, "service restart")

    def stop(self) -> None:
        self._server.shutdown()
        self._thread.join()
