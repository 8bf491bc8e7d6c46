"""`wimucal demo`: the server on embedded SQLite plus one simulated station, one URL printed.

Starts the server (uvicorn, in this process) on DATA_DIR/wimucal.db, provisions the station
`demo-station` with a fresh token and a `demo` admin account with a fresh password, then runs
`wimucal simulate` and `wimucal agent` for the station as child processes. Ctrl-C stops the
agent (its run is aborted, the table stopped), the simulator, then the server.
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
from app.services import users
from app.settings import Settings

STATION = "demo-station"
DEMO_USER = "demo"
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


def run(args: argparse.Namespace) -> int:
    data_dir = args.data_dir or Path(tempfile.mkdtemp(prefix="wimucal-demo-"))
    (data_dir / "sim").mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    password = secrets.token_urlsafe(12)
    settings = Settings(data_dir=data_dir, port=args.port, station_tokens={STATION: token})
    app = create_app(settings)
    with app.state.session_factory() as session:
        user = users.find_user(session, DEMO_USER)
        if user is None:
            users.create_user(session, DEMO_USER, "admin", password)
        else:
            users.update_user(session, DEMO_USER, password=password)
        session.commit()
    url = f"http://127.0.0.1:{args.port}"
    children = _children(data_dir, url, token, args.time_scale)
    print(f"wimucal demo: open {url}  (log in as {DEMO_USER!r}, password {password!r}; "
          f"station {STATION!r}; data in {data_dir}; Ctrl-C stops)", flush=True)
    try:
        uvicorn.run(app, host="127.0.0.1", port=args.port, log_level="warning")
    finally:
        for child in children:
            _stop(child)
    return 0
