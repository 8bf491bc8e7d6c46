"""`wimucal agent`: connect this station to the server and run what it asks until Ctrl-C.

    wimucal agent --server https://lab-server:8443 --token T [--ca-file lab-ca.pem] \\
                  --turntable /dev/serial/by-id/usb-FTDI_...-port0 \\
                  --base-station /dev/serial/by-id/usb-..._Base-if00 [--data-dir D]

--server, --token, --turntable, --base-station, --ca-file and --station-name may come from
the environment instead (WIMUCAL_SERVER, WIMUCAL_STATION_TOKEN, WIMUCAL_TURNTABLE,
WIMUCAL_BASE_STATION, WIMUCAL_CA_FILE, WIMUCAL_STATION_NAME): a service's environment file
(deploy/env/agent.env.example), which also keeps the token out of `ps`. An https:// server's
certificate is verified against the system's store, or against the lab CA alone given a CA
file (agent.tls). Ports are best given by their /dev/serial/by-id/ names: a /dev/ttyUSB<n>
name is accepted with a warning naming its stable link. Exit status: 0 after Ctrl-C /
SIGTERM, 2 when the server refuses the station for good or its certificate fails
verification (the reason is printed).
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

from agent.devices.port_names import replug_advice
from agent.station import StationAgent
from agent.tls import TlsConfigError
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


def _from_env(parser: argparse.ArgumentParser, flag: str, env: str, help_text: str,
              required: bool = True, **options) -> None:
    """A flag whose default is $env (a service's environment file sets them all); required
    when neither is given. An empty variable counts as unset."""
    default = os.environ.get(env) or None
    parser.add_argument(flag, default=default, required=required and default is None,
                        help=f"{help_text} (default: ${env})", **options)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _from_env(parser, "--server", "WIMUCAL_SERVER",
              "the server's address, e.g. https://lab-server:8443")
    _from_env(parser, "--token", "WIMUCAL_STATION_TOKEN",
              "the station token (`wimucal station add`); better in the environment than "
              "in `ps`", required=False)
    _from_env(parser, "--turntable", "WIMUCAL_TURNTABLE",
              "turntable controller port: a device path (best its /dev/serial/by-id/ name) "
              "or pyserial URL")
    _from_env(parser, "--base-station", "WIMUCAL_BASE_STATION",
              "WIMU base station port: a device path (best its /dev/serial/by-id/ name) or "
              "pyserial URL")
    parser.add_argument("--data-dir", type=Path, default=Path("agent-data"),
                        help="run directories and the upload spool (default: ./agent-data)")
    _from_env(parser, "--ca-file", "WIMUCAL_CA_FILE",
              "PEM certificate of the lab CA that signed the server's certificate; only it "
              "is trusted (unset: the system's store)", required=False, type=Path)
    _from_env(parser, "--station-name", "WIMUCAL_STATION_NAME",
              "the station's name, checked against the token's station", required=False)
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
    try:
        agent = StationAgent(url, args.token, args.turntable, args.base_station, args.data_dir,
                             station_name=args.station_name, ca_file=args.ca_file)
    except TlsConfigError as exc:
        print(f"wimucal agent: {exc}", file=sys.stderr)
        return 2
    for port in (args.turntable, args.base_station):
        advice = replug_advice(port)
        if advice:
            logging.getLogger(__name__).warning("%s", advice)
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
