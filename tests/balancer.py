"""A TCP load balancer for tests: round robin over backends, no sticky sessions, a backend
that refuses a connection skipped (as a balancer's health check would take it out). Each
client connection is relayed byte for byte to one backend until either side closes."""
from __future__ import annotations

import itertools
import socket
import threading


class RoundRobinBalancer:
    def __init__(self, backend_ports: list[int]) -> None:
        self.backend_ports = backend_ports
        self._next = itertools.cycle(range(len(backend_ports)))
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self._closed = False
        threading.Thread(target=self._accept, daemon=True).start()

    def close(self) -> None:
        self._closed = True
        self._listener.close()

    def _backend(self) -> socket.socket | None:
        for _ in self.backend_ports:
            port = self.backend_ports[next(self._next)]
            try:
                return socket.create_connection(("127.0.0.1", port), timeout=5)
            except OSError:
                continue
        return None

    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            backend = self._backend()
            if backend is None:
                client.close()
                continue
            backend.settimeout(None)
            for source, sink in ((client, backend), (backend, client)):
                threading.Thread(target=self._pipe, args=(source, sink), daemon=True).start()

    @staticmethod
    def _pipe(source: socket.socket, sink: socket.socket) -> None:
        try:
            while data := source.recv(65536):
                sink.sendall(data)
        except OSError:
            pass
        finally:
            for end in (source, sink):
                try:
                    end.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
