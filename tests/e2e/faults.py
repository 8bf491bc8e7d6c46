"""Fault-injection helpers for the end-to-end fault tests: real sockets on loopback only.

- `LinkProxy`: a TCP proxy between an agent and the server that cuts every connection on
  demand (`cut()`), after a number of agent→server bytes (so cuts land mid-frame), or refuses
  connections altogether while `down`.
- `run_dir_steps`, `stored_steps`: what the agent captured (its run directory) and what the
  server stored (the API), as comparable lists.
"""
from __future__ import annotations

import csv
import json
import socket
import threading
from pathlib import Path

PROXY_CHUNK_BYTES = 65536


class LinkProxy:
    """127.0.0.1:port → upstream 127.0.0.1:upstream_port, with cuts and outages on demand."""

    def __init__(self, upstream_port: int, *, cut_after_upstream_bytes: int | None = None):
        self.upstream_port = upstream_port
        self.cut_after_upstream_bytes = cut_after_upstream_bytes
        self.down = False            # while set, new connections are closed at once
        self.connections_accepted = 0
        self.cuts = 0                # connections this proxy ended (not the peers)
        self._lock = threading.Lock()
        self._pairs: list[tuple[socket.socket, socket.socket]] = []
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self._closed = False
        threading.Thread(target=self._accept_loop, name="proxy-accept", daemon=True).start()

    def _accept_loop(self) -> None:
        while True:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return  # the listener was closed
            if self.down:
                client.close()
                continue
            try:
                upstream = socket.create_connection(("127.0.0.1", self.upstream_port), 5)
            except OSError:
                client.close()  # the server is away: the agent sees a dropped connection
                continue
            with self._lock:
                self.connections_accepted += 1
                self._pairs.append((client, upstream))
            threading.Thread(target=self._pump, args=(client, upstream, True),
                             daemon=True).start()
            threading.Thread(target=self._pump, args=(upstream, client, False),
                             daemon=True).start()

    def _pump(self, source: socket.socket, sink: socket.socket, to_server: bool) -> None:
        forwarded_bytes = 0
        try:
            while True:
                data = source.recv(PROXY_CHUNK_BYTES)
                if not data:
                    break
                limit = self.cut_after_upstream_bytes
                if to_server and limit is not None and forwarded_bytes + len(data) > limit:
                    sink.sendall(data[:max(limit - forwarded_bytes, 0)])
                    self._cut_pair(source, sink)
                    return
                sink.sendall(data)
                forwarded_bytes += len(data)
        except OSError:
            pass
        self._close_pair(source, sink)

    def _cut_pair(self, a: socket.socket, b: socket.socket) -> None:
        with self._lock:
            self.cuts += 1
        self._close_pair(a, b)

    def _close_pair(self, a: socket.socket, b: socket.socket) -> None:
        with self._lock:
            self._pairs = [p for p in self._pairs if a not in p]
        for s in (a, b):
            try:
                s.shutdown(socket.SHUT_RDWR)  # wakes the other pump's recv at once
            except OSError:
                pass
            s.close()

    def cut(self) -> int:
        """End every open connection now, as a network failure; how many were cut."""
        with self._lock:
            pairs = list(self._pairs)
        for a, b in pairs:
            self._cut_pair(a, b)
        return len(pairs)

    def close(self) -> None:
        self._listener.close()
        self.cut()


def run_dir_steps(run_dir: Path) -> list[tuple[int, int]]:
    """(index, accepted sample rows) of every step the agent wrote to its run directory."""
    header = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
    steps = []
    for entry in header["steps"]:
        with (run_dir / entry["file"]).open(newline="") as fh:
            steps.append((entry["index"], sum(1 for _ in csv.reader(fh)) - 1))
    return steps


def stored_steps(run: dict) -> list[tuple[int, int]]:
    """(index, n_samples) of every step the server stored for `run` (GET /api/v1/runs/ID)."""
    return [(s["index"], s["n_samples"]) for s in run["steps"]]
