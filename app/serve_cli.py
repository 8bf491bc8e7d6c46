"""`wimucal serve`: the web server under uvicorn, configured by WIMUCAL_* settings or flags.

With --tls-certfile and --tls-keyfile (WIMUCAL_TLS_CERTFILE / _KEYFILE) uvicorn terminates
TLS itself: pages, API and the agents' wss:// on one port. The pair is loaded once before
the server starts, so a missing file, a key that is not the certificate's or an encrypted key
is refused with a message instead of a traceback. Exit status 2 for any refusal (bad
settings, a database that is unreachable or not at the code's schema).
"""
from __future__ import annotations

import argparse
import ssl
import sys

import uvicorn
from pydantic import ValidationError

from app.db import DatabaseNotReady, hold_sqlite_for_one_server
from app.main import create_app
from app.settings import Settings

# On SIGTERM, how long open connections may finish before they are closed: live pages hold
# SSE streams for up to a minute (app/routes/live.py), and EventSource reconnects by itself.
GRACEFUL_SHUTDOWN_S = 5
# The agents' websocket carries ~40 kB steps on a lab network: inflating them on the event
# loop was 9 % of the server's time under 16 streaming stations (py-spy, bench ingest) and
# delays every page; the bandwidth it saves (tens of kB/s per station) no lab network lacks.
WS_PER_MESSAGE_DEFLATE = False
# flag -> Settings field; a flag given on the command line overrides the environment.
OVERRIDES = {"host": "host", "port": "port", "database_url": "database_url",
             "data_dir": "data_dir", "tls_certfile": "tls_certfile",
             "tls_keyfile": "tls_keyfile"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    fields = Settings.model_fields
    parser.add_argument("--host", help=fields["host"].description)
    parser.add_argument("--port", type=int, help=fields["port"].description)
    parser.add_argument("--database-url", help=fields["database_url"].description)
    parser.add_argument("--data-dir", help=fields["data_dir"].description)
    parser.add_argument("--tls-certfile", help=fields["tls_certfile"].description)
    parser.add_argument("--tls-keyfile", help=fields["tls_keyfile"].description)


def settings_from(args: argparse.Namespace) -> Settings:
    given = {field: getattr(args, flag) for flag, field in OVERRIDES.items()
             if getattr(args, flag) is not None}
    return Settings(**given)


class TlsFilesError(ValueError):
    """The certificate and key cannot serve HTTPS; the message says why."""


def check_tls_files(settings: Settings) -> None:
    """Load the certificate and key as uvicorn will, to refuse a bad pair up front."""
    certfile, keyfile = settings.tls_certfile, settings.tls_keyfile
    if certfile is None or keyfile is None:
        return
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        # A password callback that answers nothing: an encrypted key fails here instead of
        # prompting on a service's absent terminal.
        context.load_cert_chain(certfile, keyfile, password=lambda: b"")
    except FileNotFoundError as exc:
        raise TlsFilesError(f"TLS file {exc.filename}: no such file") from None
    except (ssl.SSLError, OSError) as exc:
        raise TlsFilesError(f"TLS certificate {certfile} and key {keyfile} cannot serve HTTPS "
                            f"({exc}): expected a PEM certificate chain and its unencrypted "
                            "PEM private key") from None


def run(args: argparse.Namespace) -> int:
    try:
        settings = settings_from(args)
        check_tls_files(settings)
        server_lock = hold_sqlite_for_one_server(settings.database_url)
        app = create_app(settings, replicate=True)
    except (ValidationError, DatabaseNotReady, TlsFilesError) as exc:
        print(f"wimucal serve: {exc}", file=sys.stderr)
        return 2
    scheme = "https" if settings.serves_tls else "http"
    print(f"wimucal serving on {scheme}://{settings.host}:{settings.port} "
          f"(API docs at /docs)", flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="info",
                timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
                ws_per_message_deflate=WS_PER_MESSAGE_DEFLATE,
                ssl_certfile=settings.tls_certfile, ssl_keyfile=settings.tls_keyfile)
    if server_lock is not None:
        server_lock.close()  # held until now: another server may take the database
    return 0
