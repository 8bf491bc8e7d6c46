"""Real processes on loopback for end-to-end, fault and load tests: reusable helpers.

- `ServerProcess`: `wimucal serve` on a free port with a given database URL; stop (SIGKILL,
  as a crash) and start again on the same port and database; over HTTPS when given a
  `TlsFiles` (tests/lab_tls.py).
- `SimulatorProcess`: `wimucal simulate`, its ptys, truth file and control socket.
- `AgentProcess`: `wimucal agent` for a station token, on a simulator's ports.
- `create_station`, `api_client`: provision a station and a logged-in REST client directly
  in the server's database (the server must have migrated it: start it first).

The database fixtures (`database_url` over SQLite and PostgreSQL, `app`, `client`, ...) are
the server tests' own, from tests/app/conftest.py.
"""
from __future__ import annotations

import json
import os
import ssl
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from app.auth import csrf, sessions
from app.db import make_engine, make_session_factory
from app.services import stations
from app.settings import Settings
from tests.fixtures.database import add_user
from tests.processes import free_port, stop_process, wait_until  # noqa: F401 (re-exported)

PROJECT_ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 60.0


def _wimucal(*args: str) -> list[str]:
    return [sys.executable, "-m", "app.cli", *args]


def _log_tail(path: Path, chars: int = 3000) -> str:
    return path.read_text(errors="replace")[-chars:] if path.exists() else "(no log)"


class ServerProcess:
    """`wimucal serve` on 127.0.0.1, restartable on the same port and database."""

    def __init__(self, database_url: str, data_dir: Path, port: int | None = None, *,
                 tls=None) -> None:
        self.database_url = database_url
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.port = port or free_port()
        self.url = f"{'https' if tls else 'http'}://127.0.0.1:{self.port}"
        # What a client checks the server's certificate with (httpx's `verify`).
        self.verify: ssl.SSLContext | bool = (
            ssl.create_default_context(cafile=str(tls.ca_file)) if tls else True)
        self.tls_args = (("--tls-certfile", str(tls.certfile), "--tls-keyfile",
                          str(tls.keyfile)) if tls else ())
        self.log = self.data_dir / "server.log"
        self.process: subprocess.Popen | None = None

    def start(self) -> ServerProcess:
        self.process = subprocess.Popen(
            _wimucal("serve", "--host", "127.0.0.1", "--port", str(self.port),
                     "--database-url", self.database_url, "--data-dir", str(self.data_dir),
                     *self.tls_args),
            cwd=PROJECT_ROOT, stdout=self.log.open("ab"), stderr=subprocess.STDOUT)
        wait_until(self._ready, START_TIMEOUT_S, f"the server on {self.url}")
        return self

    def _ready(self) -> bool:
        assert self.process is not None, "start() first"
        if self.process.poll() is not None:
            raise AssertionError(f"the server exited: {_log_tail(self.log)}")
        try:  # /readyz: migrated and answering (/openapi.json cost ~0.3 CPU-s to render)
            return httpx.get(self.url + "/readyz", timeout=2,
                             verify=self.verify).status_code == 200
        except httpx.HTTPError:
            return False

    def kill(self) -> None:
        """SIGKILL: the server vanishes as in a crash or power cut."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(10)

    def settings(self) -> Settings:
        return Settings(data_dir=self.data_dir, database_url=self.database_url)


class SimulatorProcess:
    """`wimucal simulate`: `ports` holds turntable, base_station, truth and control."""

    def __init__(self, work_dir: Path, *, seed: int = 1, time_scale: float = 8.0,
                 extra_args: tuple[str, ...] = (), unit: Path | None = None) -> None:
        """The unit drawn from `seed`, or the one in the truth file `unit` (which the
        simulator then only reads)."""
        self.log = Path(work_dir) / "simulate.log"
        which = ("--unit", str(unit)) if unit is not None else \
            ("--seed", str(seed), "--truth-out", str(Path(work_dir) / "truth.json"))
        self.process = subprocess.Popen(
            _wimucal("simulate", *which, "--time-scale", str(time_scale), *extra_args),
            cwd=PROJECT_ROOT, stdout=subprocess.PIPE, stderr=self.log.open("ab"), text=True)
        assert self.process.stdout is not None  # stdout=PIPE
        line = self.process.stdout.readline()
        if not line:
            raise AssertionError(f"the simulator exited: {_log_tail(self.log)}")
        self.ports: dict[str, str] = json.loads(line)

    def truth(self) -> dict:
        return json.loads(Path(self.ports["truth"]).read_text())

    def stop(self) -> None:
        stop_process(self.process)


class AgentProcess:
    """`wimucal agent` for one station, its token passed in the environment."""

    def __init__(self, server_url: str, token: str, ports: dict[str, str], data_dir: Path,
                 station_name: str, extra_args: tuple[str, ...] = ()) -> None:
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.station_name = station_name
        self.log = self.data_dir / "agent.log"
        self.process = subprocess.Popen(
            _wimucal("agent", "--server", server_url, "--turntable", ports["turntable"],
                     "--base-station", ports["base_station"], "--data-dir", str(self.data_dir),
                     "--station-name", station_name, *extra_args),
            cwd=PROJECT_ROOT, env={**os.environ, "WIMUCAL_STATION_TOKEN": token},
            stdout=self.log.open("ab"), stderr=subprocess.STDOUT)

    def spool_files(self) -> list[Path]:
        return sorted((self.data_dir / "spool").glob("*.json"))

    def stop(self) -> int:
        return stop_process(self.process)


def _session_factory(database_url: str):
    engine = make_engine(database_url)
    return engine, make_session_factory(engine)


def create_station(database_url: str, name: str) -> str:
    """A new station in the (migrated) database; returns its token."""
    engine, factory = _session_factory(database_url)
    try:
        with factory() as session:
            _, token = stations.create_station(session, name)
            session.commit()
    finally:
        engine.dispose()
    return token


def api_client(server: ServerProcess, role: str = "operator",
               username: str | None = None) -> httpx.Client:
    """A REST client logged in as a new user of `role` (session cookie + CSRF header)."""
    engine, factory = _session_factory(server.database_url)
    try:
        with factory() as session:
            user = add_user(session, username or f"{role}-{free_port()}", role)
            cookie = sessions.start_session(session, user, server.settings())
            session.commit()
    finally:
        engine.dispose()
    client = httpx.Client(base_url=server.url, timeout=30, verify=server.verify)
    client.cookies.set(sessions.SESSION_COOKIE, cookie)
    client.headers[csrf.CSRF_HEADER] = csrf.token_for(server.settings().secret_key, cookie)
    return client


@pytest.fixture
def server(database_url, tmp_path):
    """A running `wimucal serve` on a fresh database (both SQLite and PostgreSQL)."""
    process = ServerProcess(database_url, tmp_path / "server").start()
    yield process
    process.kill()


@pytest.fixture
def station_stack(server, tmp_path):
    """Factory: station_stack(name, seed, time_scale) -> (token, simulator, agent), online."""
    started = []

    def make(name: str = "lab-1", *, seed: int = 1, time_scale: float = 8.0):
        token = create_station(server.database_url, name)
        simulator = SimulatorProcess(tmp_path, seed=seed, time_scale=time_scale)
        started.append(simulator)
        agent = AgentProcess(server.url, token, simulator.ports, tmp_path / f"agent-{name}",
                             name)
        started.append(agent)
        with api_client(server, "operator") as api:
            wait_until(lambda: any(s["name"] == name and s["online"]
                                   for s in api.get("/api/v1/stations").json()),
                       START_TIMEOUT_S, f"station {name} online ({agent.log})")
        return token, simulator, agent

    yield make
    for process in reversed(started):
        process.stop()
