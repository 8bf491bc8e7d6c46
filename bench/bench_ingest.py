"""Ingest throughput: steps/s and samples/s stored by one server while N stations stream.

Issue 4 asks for SQLite and PostgreSQL with 1, 4 and 16 stations streaming at once. The server
is a real `wimucal serve` process (uvicorn) on loopback; the stations are synthetic agents,
one thread each, speaking the real protocol (app.contracts.protocol models, the `websockets` client)
without a turntable: hello, run_started, then STEPS step messages of SAMPLES x 13 channels,
at most WINDOW unacknowledged at a time (acks come only after each step's commit). The
messages are encoded before the clock starts, so the figures are the server's: the time from
the first step sent (all stations released together) to the last step's ack.

Run: .venv/bin/python -m bench ingest [--stations 1 4 16] [--steps 50] [--samples 600]
     [--repeats 3] [--db sqlite postgresql]  → table on stdout, JSON in bench/results/ingest.json
     PostgreSQL: 127.0.0.1:5432, user postgres, a scratch database `wimucal_bench_ingest`
     (dropped and recreated).
"""
from __future__ import annotations

import argparse
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402
import numpy as np  # noqa: E402
import psycopg  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from app.contracts.channels import CHANNELS  # noqa: E402
from app.contracts.protocol import (  # noqa: E402
    PROTOCOL_VERSION,
    Hello,
    RunStarted,
    Samples,
    StepMessage,
    parse_server_message,
)
from app.db import make_engine, make_session_factory, upgrade_database  # noqa: E402
from app.services import profiles, runs, stations  # noqa: E402
from bench.common import print_table, write_results  # noqa: E402

POSTGRES_ADMIN = "postgresql://postgres@127.0.0.1:5432/test"
POSTGRES_BENCH = "postgresql+psycopg://postgres@127.0.0.1:5432/wimucal_bench_ingest"
SAMPLE_RATE_HZ = 200.0
# Steps in flight per station: the agent resends what is unacknowledged, so a small window
# keeps the link busy while the server commits.
WINDOW = 8
SERVER_START_TIMEOUT_S = 60.0
RECEIVE_TIMEOUT_S = 120.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# The server takes a step only within its run's plan: gyrtst2p plans 52, enough for --steps.
PROFILE = "gyrtst2p"


def _header(serial: str) -> dict:
    return {"format": "wimucal-run/1", "device_serial": serial, "device_model": "bench",
            "stimulus": "rate", "radius_m": None, "centripetal_sign": None,
            "sample_rate_hz": SAMPLE_RATE_HZ, "orientation": "+z", "aligned_axis": "z",
            "aligned_sign": 1, "profile": PROFILE,
            "software_version": "bench",
            "channels": [{"name": n, "kind": k, "unit": u} for n, k, u in CHANNELS], "steps": []}


def _step_frames(run_id: int, steps: int, samples: int, seed: int) -> list[str]:
    rng = np.random.default_rng(seed)
    frames = []
    for index in range(steps):
        rate_dps = float(np.linspace(-300, 300, steps)[index])
        codes = rng.integers(1500, 2900, size=(samples, len(CHANNELS)), dtype=np.int64)
        table_rate_dps = rate_dps + rng.normal(0.0, 0.05, samples)
        frames.append(StepMessage(run_id=run_id, index=index, commanded_rate_dps=rate_dps,
                                  samples=Samples.from_arrays(np.arange(samples) / SAMPLE_RATE_HZ,
                                                              table_rate_dps, codes)).to_json())
    return frames


class Agent(threading.Thread):
    """One synthetic station: connects and starts its run, then streams on `go`."""

    def __init__(self, url: str, token: str, run_id: int, serial: str, frames: list[str],
                 go: threading.Barrier) -> None:
        super().__init__(daemon=True)
        self.url, self.token, self.run_id, self.frames, self.go = url, token, run_id, frames, go
        self.serial = serial
        self.done_at_s: float | None = None
        self.error: BaseException | None = None

    def _ack(self, ws) -> None:
        reply = parse_server_message(ws.recv(timeout=RECEIVE_TIMEOUT_S))
        if reply.type != "ack":
            raise RuntimeError(f"run {self.run_id}: expected an ack, got {reply}")

    def run(self) -> None:
        try:
            with connect(self.url, max_size=None) as ws:
                ws.send(Hello(protocol_version=PROTOCOL_VERSION, token=self.token).to_json())
                assert parse_server_message(ws.recv(timeout=RECEIVE_TIMEOUT_S)).type == "welcome"
                ws.send(RunStarted(run_id=self.run_id, header=_header(self.serial))
                        .to_json())
                self._ack(ws)
                self.go.wait()
                in_flight = 0
                for frame in self.frames:
                    if in_flight == WINDOW:
                        self._ack(ws)
                        in_flight -= 1
                    ws.send(frame)
                    in_flight += 1
                for _ in range(in_flight):
                    self._ack(ws)
                self.done_at_s = time.perf_counter()
        except BaseException as exc:  # noqa: BLE001 - reported by the main thread
            self.error = exc
            self.go.abort()


def _fresh_database(db: str, work: Path) -> str:
    if db == "sqlite":
        return f"sqlite:///{work / 'ingest.db'}"
    with psycopg.connect(POSTGRES_ADMIN, autocommit=True) as admin:
        admin.execute("DROP DATABASE IF EXISTS wimucal_bench_ingest WITH (FORCE)")
        admin.execute("CREATE DATABASE wimucal_bench_ingest")
    return POSTGRES_BENCH


def _serial(station: int, repeat: int) -> str:
    return f"B{station:02d}-{repeat}"


def _provision(database_url: str, n_stations: int, repeats: int) -> list[tuple[str, list[int]]]:
    """(token, one queued run id per repeat) for each station; the run of station s in
    repeat r is for device _serial(s, r)."""
    upgrade_database(database_url)
    engine = make_engine(database_url)
    try:
        with make_session_factory(engine)() as session:
            profiles.sync_profiles(session)
            provisioned = []
            for s in range(n_stations):
                _, token = stations.create_station(session, f"bench-{s}")
                run_ids = [runs.create_run(session, station_name=f"bench-{s}",
                                           device_serial=_serial(s, r), profile_name=PROFILE,
                                           orientation="+z", radius_m=None,
                                           operator="bench").id for r in range(repeats)]
                provisioned.append((token, run_ids))
            session.commit()
    finally:
        engine.dispose()
    return provisioned


def _serve(database_url: str, work: Path) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
         "--database-url", database_url, "--data-dir", str(work / "server")],
        cwd=ROOT, stdout=(work / "server.log").open("ab"), stderr=subprocess.STDOUT)
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while True:
        if server.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the server did not start: {(work / 'server.log').read_text()}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=2).status_code == 200:
                return server, f"ws://127.0.0.1:{port}/agent/ws"
        except httpx.HTTPError:
            time.sleep(0.1)


def _stream_once(url: str, provisioned, repeat: int, steps: int, samples: int) -> float:
    """Seconds from the release of every station to the last step's ack."""
    go = threading.Barrier(len(provisioned) + 1)
    agents = [Agent(url, token, run_ids[repeat], _serial(s, repeat),
                    _step_frames(run_ids[repeat], steps, samples, seed=run_ids[repeat]), go)
              for s, (token, run_ids) in enumerate(provisioned)]
    for agent in agents:
        agent.start()
    go.wait()
    started_s = time.perf_counter()
    for agent in agents:
        agent.join()
    failed = [a.error for a in agents if a.error is not None]
    if failed:
        raise RuntimeError(f"{len(failed)} stations failed: {failed[0]!r}")
    return max(a.done_at_s or started_s for a in agents) - started_s


def measure(db: str, n_stations: int, steps: int, samples: int, repeats: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="wimucal-bench-ingest-") as tmp:
        work = Path(tmp)
        database_url = _fresh_database(db, work)
        provisioned = _provision(database_url, n_stations, repeats)
        server, url = _serve(database_url, work)
        try:
            wall_s = [_stream_once(url, provisioned, r, steps, samples) for r in range(repeats)]
        finally:
            server.terminate()
            server.wait(30)
    steps_total = n_stations * steps
    median_s = statistics.median(wall_s)
    return {"db": db, "stations": n_stations, "steps": steps_total,
            "samples": steps_total * samples, "median_s": median_s,
            "steps_per_s": steps_total / median_s,
            "samples_per_s": steps_total * samples / median_s,
            "min_s": min(wall_s), "max_s": max(wall_s)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--stations", type=int, nargs="+", default=[1, 4, 16])
    parser.add_argument("--steps", type=int, default=50, help="steps per station")
    parser.add_argument("--samples", type=int, default=600, help="samples per step")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--db", nargs="+", default=["sqlite", "postgresql"],
                        choices=["sqlite", "postgresql"])
    args = parser.parse_args()
    rows = [measure(db, n, args.steps, args.samples, args.repeats)
            for db in args.db for n in args.stations]
    print_table(rows, ["db", "stations", "steps", "samples", "median_s", "steps_per_s",
                       "samples_per_s", "min_s", "max_s"])
    path = write_results("ingest", {
        "what": "steps/s and samples/s stored (acked after commit) by one `wimucal serve`, "
                "N synthetic agents streaming at once over websockets on loopback",
        "steps_per_station": args.steps, "samples_per_step": args.samples,
        "channels": len(CHANNELS), "window": WINDOW, "repeats": args.repeats, "rows": rows})
    print(f"results: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
