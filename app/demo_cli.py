"""`wimucal demo`: the server on embedded SQLite plus one simulated station, one URL printed.

Starts the server (uvicorn, in this process) on DATA_DIR/wimucal.db, provisions the station
`demo-station` with a fresh token, and the `demo` admin account and `demo-export` API token
with fresh secrets (app/services/demo_credentials.py), then runs `wimucal simulate` and
`wimucal agent` for the station as child processes, and prints the URL, the login and the
token. Ctrl-C (or SIGTERM) stops the agent (its run is aborted, the table stopped), the
simulator, then the server.
"""
from __future__ import annotations

import argparse
import json
import os
import secrets
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import uvicorn

from app.main import create_app
from app.serve_cli import GRACEFUL_SHUTDOWN_S, WS_PER_MESSAGE_DEFLATE
from app.services.demo_credentials import provision_demo_credentials
from app.settings import Settings

STATION = "demo-station"
# The quick profile takes ~15 s of table time: at 4x it finishes in a few seconds of wall time.
DEFAULT_TIME_SCALE = 4.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=8000, help="web server port (default 8000)")
    parser.add_argument("--time-scale", type=float, default=DEFAULT_TIME_SCALE,
                        help=f"simulated seconds per wall second (default {DEFAULT_TIME_SCALE:g})")
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="database, run directories and logs (default: a new temporary "
                             "directory)")


def _children(data_dir: Path, url: str, token: str, time_scale: float) -> list[subprocess.Popen]:
    command = [sys.executable, "-m", "app.cli"]
    simulator = subprocess.Popen(
        [*command, "simulate", "--seed", "1", "--time-scale", str(time_scale),
         "--truth-out", str(data_dir / "sim" / "truth.json")],
        stdout=subprocess.PIPE, stderr=(data_dir / "simulate.log").open("ab"), text=True)
    assert simulator.stdout is not None  # stdout=PIPE
    ports = json.loads(simulator.stdout.readline())
    agent = subprocess.Popen(
        [*command, "agent", "--server", url, "--turntable", ports["turntable"],
         "--base-station", ports["base_station"], "--data-dir", str(data_dir / "agent"),
         "--station-name", STATION],
        env={**os.environ, "WIMUCAL_STATION_TOKEN": token},
        stdout=(data_dir / "agent.log").open("ab"), stderr=subprocess.STDOUT)
    return [agent, simulator]


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _stop_on_sigterm(_signum, _frame) -> None:
    # uvicorn handles SIGTERM itself, then raises it again once the server is down; without a
    # handler of ours that would kill this process before it stops its children.
    raise SystemExit(0)


def run(args: argparse.Namespace) -> int:
    data_dir = args.data_dir or Path(tempfile.mkdtemp(prefix="wimucal-demo-"))
    (data_dir / "sim").mkdir(parents=True, exist_ok=True)
    station_token = secrets.token_urlsafe(32)
    settings = Settings(data_dir=data_dir, port=args.port, station_tokens={STATION: station_token})
    app = create_app(settings)
    with app.state.session_factory() as session:
        username, password, api_token = provision_demo_credentials(session)
        session.commit()
    url = f"http://127.0.0.1:{args.port}"
    children = _children(data_dir, url, station_token, args.time_scale)
    print(f"wimucal demo: open {url}\n"
          f"  login:     {username} / {password}  (admin)\n"
          f"  API token: {api_token}  (read-only; e.g. curl -H 'Authorization: Bearer "
          f"{api_token}' {url}/api/v1/export/calibrations)\n"
          f"  station {STATION!r}; data in {data_dir}; Ctrl-C stops", flush=True)
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    try:
        uvicorn.run(app, host="127.0.0.1", port=args.port, log_level="warning",
                    timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
                    ws_per_message_deflate=WS_PER_MESSAGE_DEFLATE)
    finally:
        for child in children:
            _stop(child)
    return 0
