"""`wimucal agent`: connect this station to the server and run what it asks until Ctrl-C.

    wimucal agent --server http://lab-server:8000 --token T \\
                  --turntable /dev/ttyUSB0 --base-station /dev/ttyUSB1 [--data-dir D]

The token may come from WIMUCAL_STATION_TOKEN instead, to keep it out of `ps`. Exit status:
0 after Ctrl-C / SIGTERM, 2 when the server refuses the station for good (the reason is
printed).
"""
from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

from agent.station import StationAgent
from app.contracts.protocol import PROTOCOL_VERSION

AGENT_PATH = "/agent/ws"


def agent_url(server: str) -> str:
    """The websocket URL for a server given as http(s)://host:port or ws(s)://host:port/path."""
    parts = urlsplit(server)
    scheme = {"http": "ws", "https": "wss", "ws": "ws", "wss": "wss"}.get(parts.scheme)
    if scheme is None or not parts.netloc:
        raise ValueError(f"--server {server!r}: expected http://host:port (or ws://...)")
    path = parts.path if parts.path not in ("", "/") else AGENT_PATH
    return urlunsplit((scheme, parts.netloc, path, parts.query, ""))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--server", required=True,
                        help="the server's address, e.g. http://lab-server:8000")
    parser.add_argument("--token", default=os.environ.get("WIMUCAL_STATION_TOKEN"),
                        help="the station token (`wimucal station add`); default: "
                             "$WIMUCAL_STATION_TOKEN")
    parser.add_argument("--turntable", required=True,
                        help="turntable controller port: a device path or pyserial URL")
    parser.add_argument("--base-station", required=True,
                        help="WIMU base station port: a device path or pyserial URL")
    parser.add_argument("--data-dir", type=Path, default=Path("agent-data"),
                        help="run directories and the upload spool (default: ./agent-data)")
    parser.add_argument("--station-name", default=None,
                        help="the station's name, checked against the token's station")
    parser.add_argument("--log-level", default="INFO",
                        choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not args.token:
        print("wimucal agent: no station token: pass --token or set WIMUCAL_STATION_TOKEN",
              file=sys.stderr)
        return 2
    try:
        url = agent_url(args.server)
    except ValueError as exc:
        print(f"wimucal agent: {exc}", file=sys.stderr)
        return 2
    agent = StationAgent(url, args.token, args.turntable, args.base_station, args.data_dir,
                         station_name=args.station_name)
    stopping = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stopping.set())
    logging.getLogger(__name__).info("agent for %s (protocol %d), data in %s", url,
                                     PROTOCOL_VERSION, args.data_dir)
    agent.start()
    while not stopping.is_set() and not agent.link.wait_stopped(0.2):
        pass
    agent.stop()
    if agent.link.fatal_reason:
        print(f"wimucal agent: {agent.link.fatal_reason}", file=sys.stderr)
        return 2
    return 0
