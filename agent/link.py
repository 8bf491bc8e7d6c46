"""The agent's websocket link to the server: dial out, say hello, forward, resend, reconnect.

Store first, upload second: `send()` puts a reliable message (run_started, step,
run_finished) in the spool on disk before anything goes on the wire, and only the server's
ack deletes it. Every connection starts by resending everything still unacknowledged, in
order, so a message is never lost to an outage; the server stores idempotently on
(run, index), so a resend of something stored but not yet acked is acked again.

Status messages are not spooled: while offline only the latest is kept, and it is sent as
soon as the link is back. The link reconnects with capped, jittered exponential backoff
until `stop()`, or until the server refuses the station for good (bad token, protocol
version, another connection with the same token), which sets `fatal_reason`.

Over wss:// the server's certificate is verified (agent.tls: the system's store, or the lab
CA in `ca_file` alone); a certificate that fails verification is fatal too, with a message
saying what to fix. The URL's scheme is never changed: no fallback to ws://.
"""
from __future__ import annotations

import logging
import random
import ssl
import threading
from collections.abc import Callable
from pathlib import Path

from websockets.exceptions import ConnectionClosed, InvalidURI, WebSocketException
from websockets.sync.client import ClientConnection, connect

from agent.spool import Spool
from agent.tls import TlsConfigError, client_context, describe_failure
from app.contracts.protocol import (
    FATAL_CLOSE_CODES,
    PROTOCOL_VERSION,
    Abort,
    Ack,
    Hello,
    ProtocolError,
    Reliable,
    ServerError,
    Start,
    Status,
    Welcome,
    parse_server_message,
)

log = logging.getLogger(__name__)


# Refusals that say the run itself can never take a message from this station.
_WHOLE_RUN_CODES = frozenset({"unknown_run", "foreign_run", "run_not_started"})


def _refuses_whole_run(error: ServerError) -> bool:
    """Whether a non-retryable refusal sets aside the whole run, not just its message: the run
    takes nothing of ours, or its header was refused (its steps could never follow it)."""
    return error.code in _WHOLE_RUN_CODES or (
        error.index == "started" and error.code in ("bad_header", "header_mismatch"))


class Link:
    """One station's connection to the server, kept up by a background thread."""

    def __init__(self, url: str, token: str, spool: Spool, *,
                 on_command: Callable[[Start | Abort], None],
                 station_name: str | None = None, software_version: str = "",
                 active_run_id: Callable[[], int | None] = lambda: None,
                 backoff_initial_s: float = 0.2, backoff_max_s: float = 5.0,
                 open_timeout_s: float = 5.0, ping_interval_s: float = 5.0,
                 ca_file: Path | None = None) -> None:
        """Raises agent.tls.TlsConfigError for an unusable `ca_file`, or one given for a
        ws:// URL (a CA file means the lab wants TLS: plain ws:// would ignore it)."""
        self.url = url
        self.ca_file = ca_file
        self._ssl: ssl.SSLContext | None = None
        if url.startswith("wss://"):
            self._ssl = client_context(ca_file)
        elif ca_file is not None:
            raise TlsConfigError(f"a CA file ({ca_file}) is for a server reached over TLS, "
                                 f"but {url} is plain ws://: give the server as https://")
        self.token = token
        self.spool = spool
        self.on_command = on_command
        self.station_name = station_name
        self.software_version = software_version
        self.active_run_id = active_run_id
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.open_timeout_s = open_timeout_s
        self.ping_interval_s = ping_interval_s
        self.online = threading.Event()
        self.station: str | None = None        # the name the server's welcome gave us
        self.fatal_reason: str | None = None
        self.connections = 0                   # welcomed connections so far
        self._stopping = threading.Event()
        self._stopped = threading.Event()
        self._wake = threading.Condition()
        self._spool_dirty = False
        self._answered = False                 # the server has acked or refused on this link
        self._latest_status: Status | None = None
        self._status_pending = False
        self._ws: ClientConnection | None = None
        self._thread = threading.Thread(target=self._run, name="agent-link", daemon=True)

    # -- what the station calls ------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def send(self, message: Reliable) -> None:
        """Spool `message` durably (returns once it is on disk), then send it when online."""
        self.spool.put(message)
        with self._wake:
            self._spool_dirty = True
            self._wake.notify_all()

    def send_status(self, status: Status) -> None:
        """Send the latest status when possible; older unsent ones are dropped."""
        with self._wake:
            self._latest_status = status
            self._status_pending = True
            self._wake.notify_all()

    def stop(self) -> None:
        self._stopping.set()
        with self._wake:
            self._wake.notify_all()
        ws = self._ws
        if ws is not None:
            ws.close()
        if self._thread.is_alive():
            self._thread.join()

    def wait_stopped(self, timeout_s: float | None = None) -> bool:
        """Wait until the link has given up for good (stop() or a fatal refusal)."""
        return self._stopped.wait(timeout_s)

    # -- the connection loop ---------------------------------------------------------------

    def _run(self) -> None:
        delay_s = self.backoff_initial_s
        try:
            while not self._stopping.is_set():
                welcomed = self._connect_once()
                if self.fatal_reason or self._stopping.is_set():
                    return
                delay_s = self.backoff_initial_s if welcomed else min(delay_s * 2,
                                                                      self.backoff_max_s)
                # Jitter spreads the reconnects of many stations after a server restart.
                self._stopping.wait(delay_s * random.uniform(0.5, 1.0))
        finally:
            self._stopped.set()

    def _connect_once(self) -> bool:
        """One connection's life; True if the server welcomed us."""
        try:
            ws = connect(self.url, ssl=self._ssl, open_timeout=self.open_timeout_s,
                         ping_interval=self.ping_interval_s,
                         ping_timeout=2 * self.ping_interval_s, close_timeout=2.0)
        except InvalidURI as exc:
            self.fatal_reason = f"bad server URL {self.url!r}: {exc}"
            log.error("%s", self.fatal_reason)
            return False
        except ssl.SSLCertVerificationError as exc:
            # Before OSError (its base): retrying cannot fix whom we trust.
            self.fatal_reason = describe_failure(exc, self.url, self.ca_file)
            log.error("%s", self.fatal_reason)
            return False
        except ssl.SSLError as exc:
            # E.g. a plain-http server on that port: a deployment fault, but one a restart of
            # the server (or its proxy) can mend, so keep trying.
            log.warning("TLS handshake with %s failed: %s (does it serve https?)", self.url, exc)
            return False
        except (OSError, TimeoutError, WebSocketException) as exc:
            log.info("cannot reach %s: %s", self.url, exc)
            return False
        self._ws = ws
        with self._wake:
            self._answered = False
        welcomed = False
        sender = None
        try:
            with ws:
                ws.send(self._hello().to_json())
                self.station = self._await_welcome(ws)
                welcomed = True
                self.connections += 1
                held = self.spool.after(-1)  # the backlog: what was put before we were online
                self.online.set()
                log.info("connected to %s as station %s", self.url, self.station)
                sender = threading.Thread(target=self._send_loop, args=(ws, held),
                                          name="agent-link-send", daemon=True)
                sender.start()
                while True:
                    self._dispatch(ws.recv())
        except ConnectionClosed as exc:
            self._note_close(exc)
        except (OSError, TimeoutError, WebSocketException) as exc:
            log.warning("link to %s failed: %s", self.url, exc)
        finally:
            self.online.clear()
            self._ws = None
            if sender is not None:
                with self._wake:
                    self._wake.notify_all()
                sender.join()
        return welcomed

    def _hello(self) -> Hello:
        return Hello(protocol_version=PROTOCOL_VERSION, token=self.token,
                     station_name=self.station_name, software_version=self.software_version,
                     active_run_id=self.active_run_id(), pending=self.spool.pending_runs())

    def _await_welcome(self, ws: ClientConnection) -> str:
        """The station name the server welcomes us as; raises if the connection ends first."""
        while True:
            message = self._parse(ws.recv(timeout=self.open_timeout_s))
            if isinstance(message, Welcome):
                return message.station
            if isinstance(message, ServerError):
                log.error("server refused the hello: %s", message.message)

    def _note_close(self, exc: ConnectionClosed) -> None:
        code = exc.rcvd.code if exc.rcvd else None
        reason = exc.rcvd.reason if exc.rcvd else ""
        if code in FATAL_CLOSE_CODES:
            self.fatal_reason = f"the server refused this station: {reason} (close code {code})"
            log.error("%s", self.fatal_reason)
        elif not self._stopping.is_set():
            log.warning("link to %s closed (code %s%s); will reconnect and resend", self.url,
                        code, f": {reason}" if reason else "")

    @staticmethod
    def _parse(frame: str | bytes):
        try:
            return parse_server_message(frame)
        except ProtocolError as exc:
            log.error("ignoring a bad message from the server: %s", exc)
            return None

    def _dispatch(self, frame: str | bytes) -> None:
        message = self._parse(frame)
        if isinstance(message, Ack):
            self.spool.ack(message.run_id, message.index)
        elif isinstance(message, (Start, Abort)):
            self.on_command(message)
        elif isinstance(message, ServerError):
            log.error("server error (%s): %s", message.code, message.message)
            if not message.retryable and message.run_id is not None:
                whole_run = _refuses_whole_run(message)
                if whole_run or message.index is not None:
                    self.spool.set_aside(message.run_id, None if whole_run else message.index,
                                         message.message)
        if isinstance(message, (Ack, ServerError)):
            with self._wake:
                self._answered = True
                self._wake.notify_all()

    def _send_loop(self, ws: ClientConnection, held: list[tuple[int, str]]) -> None:
        """Send the spool from its start (the resend), then whatever is put (new or replaced),
        until closed.

        A resend starts with the first message `held` alone, and the rest follow once the
        server has answered it: a link that drops after every few tens of kB, before any ack
        is back, would otherwise carry the same backlog again and again and never move on.
        This way each connection gets at least one message acked."""
        sent_revision = -1
        probe_revision = held[0][0] if held else None
        with self._wake:
            self._spool_dirty = True
            self._status_pending = self._latest_status is not None
        try:
            if held:
                ws.send(held[0][1])
                with self._wake:
                    self._wake.wait_for(lambda: self._answered or self._ws is not ws
                                        or self._stopping.is_set())
            while True:
                with self._wake:
                    self._wake.wait_for(lambda: self._spool_dirty or self._status_pending
                                        or self._ws is not ws or self._stopping.is_set())
                    if self._ws is not ws or self._stopping.is_set():
                        return
                    status = self._latest_status if self._status_pending else None
                    self._status_pending = False
                    self._spool_dirty = False
                if status is not None:
                    ws.send(status.to_json())
                # Spool order is not revision order when a held message was replaced.
                for revision, text in self.spool.after(sent_revision):
                    if revision != probe_revision:  # a refused probe is not sent twice
                        ws.send(text)
                    sent_revision = max(sent_revision, revision)
        except (ConnectionClosed, OSError):
            return  # the receive loop sees the closure and reconnects
