"""A lab's private CA and the server's certificate, made in the test with trustme (which
builds them with the cryptography package): what `wimucal serve --tls-*` and
`wimucal agent --ca-file` are given on a real site."""
from __future__ import annotations

import socket
import threading
from dataclasses import dataclass
from pathlib import Path

import trustme


@dataclass(frozen=True)
class TlsFiles:
    certfile: Path   # the server's certificate chain, PEM
    keyfile: Path    # its private key, PEM, unencrypted
    ca_file: Path    # the CA that signed it: what the agents and browsers trust


def lab_ca_files(directory: Path, *host_names: str) -> TlsFiles:
    """A new CA, and a server certificate it signed for `host_names`, written to directory."""
    directory.mkdir(parents=True, exist_ok=True)
    ca = trustme.CA(organization_name="wimucal test lab")
    server_cert = ca.issue_cert(*host_names)
    files = TlsFiles(directory / "server.pem", directory / "server.key", directory / "ca.pem")
    files.certfile.write_bytes(b"".join(blob.bytes() for blob in server_cert.cert_chain_pems))
    server_cert.private_key_pem.write_to_path(str(files.keyfile))
    ca.cert_pem.write_to_path(str(files.ca_file))
    return files


class RecordingRelay:
    """A TCP relay on 127.0.0.1 to `upstream_port` that keeps the first bytes each client
    sent: a TLS client's start with a handshake record (0x16 0x03), a plain websocket's with
    b"GET". It shows what an agent put on the wire, which the TLS server does not log."""

    TLS_HANDSHAKE = b"\x16\x03"

    def __init__(self, upstream_port: int) -> None:
        self.upstream_port = upstream_port
        self.first_bytes: list[bytes] = []
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return  # closed
            threading.Thread(target=self._relay, args=(client,), daemon=True).start()

    def _relay(self, client: socket.socket) -> None:
        with client, socket.create_connection(("127.0.0.1", self.upstream_port)) as upstream:
            first = client.recv(65536)
            self.first_bytes.append(first)
            upstream.sendall(first)
            back = threading.Thread(target=_pump, args=(upstream, client), daemon=True)
            back.start()
            _pump(client, upstream)
            back.join()

    def close(self) -> None:
        self._listener.close()


def _pump(source: socket.socket, sink: socket.socket) -> None:
    try:
        while data := source.recv(65536):
            sink.sendall(data)
    except OSError:
        pass
    finally:
        try:
            sink.shutdown(socket.SHUT_WR)
        except OSError:
            pass
