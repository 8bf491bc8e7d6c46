"""REST latency with a full lab's history: a unit's history and an export page.

Issue 4 asks for p95 with 10,000 units x 20 runs stored. The store is built by bulk insert
(two gyro calibrations per run, one approved, so 200,000 export records), then timed through
the whole app (routing, queries, serialisation) with httpx's in-process ASGI transport:
- history: GET /api/v1/devices/{serial} for random serials (20 runs, 40 calibrations each);
- export: GET /api/v1/export/calibrations?since=<random cursor>&limit=100.

Run: .venv/bin/python bench/bench_api.py [--units N] [--runs-per-unit M] [--db sqlite|postgresql]
     → table on stdout, JSON in bench/results/api.json. PostgreSQL: 127.0.0.1:5432, user postgres,
     a scratch database `wimucal_bench` (dropped and recreated).
"""
from __future__ import annotations

import argparse
import json
import platform
import random
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import psycopg  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402
from sqlalchemy import insert  # noqa: E402

from app.main import create_app  # noqa: E402
from app.models import Calibration, CalibrationReview, Device, Run, Station  # noqa: E402
from app.services import export, tokens  # noqa: E402
from app.settings import Settings  # noqa: E402

POSTGRES_ADMIN = "postgresql://postgres@127.0.0.1:5432/test"
POSTGRES_BENCH = "postgresql+psycopg://postgres@127.0.0.1:5432/wimucal_bench"
CHUNK_ROWS = 20_000
REQUESTS = 300
T0 = datetime(2026, 1, 1, tzinfo=UTC)
# What the engine stores per channel, cut to the size of its scalars (the step table is
# left out: it does not change which rows a query touches).
RESULT = {"channel": "", "unit": "deg/s", "range_min": -300.0, "range_max": 300.0,
          "asymmetry_pct": 0.1, "chi2": 4.2, "n_steps_used": 6, "steps_excluded": [],
          "model": {"direction": "raw -> physical"}}


def _chunks(rows):
    for start in range(0, len(rows), CHUNK_ROWS):
        yield rows[start:start + CHUNK_ROWS]


def build(engine, units: int, runs_per_unit: int) -> None:
    """Bulk-insert the store; ids are given so the rows can reference each other."""
    with engine.begin() as connection:
        connection.execute(insert(Station), [{"id": 1, "name": "bench", "revoked": False,
                                              "token_sha256": "0" * 64, "created_at": T0}])
        connection.execute(insert(Device), [{"id": d + 1, "serial": f"WIMU-{d:05d}",
                                             "model": "WIMU-T1", "created_at": T0}
                                            for d in range(units)])
        runs, calibrations, reviews = [], [], []
        for d in range(units):
            for r in range(runs_per_unit):
                run_id = d * runs_per_unit + r + 1
                at = T0 + timedelta(minutes=run_id)
                runs.append({"id": run_id, "device_id": d + 1, "station_id": 1,
                             "profile_name": "quick", "profile_snapshot": {"name": "quick"},
                             "orientation": "+z,+x", "kind": "calibration",
                             "status": "completed", "created_at": at, "started_at": at,
                             "finished_at": at})
                for k, channel in enumerate(("gyro_z_440", "gyro_z_2000")):
                    calibrations.append({
                        "id": 2 * run_id - 1 + k, "run_id": run_id, "channel": channel,
                        "version": 1, "method": "robust", "algorithm_version": "bench",
                        "unit": "deg/s", "role": "aligned", "sensitivity": 3.7,
                        "sensitivity_stderr": 0.001, "zero_offset_lsb": 2211.8,
                        "zero_offset_stderr": 0.1, "nonlinearity_pct_fs": 0.2,
                        "result": {**RESULT, "channel": channel}, "created_at": at,
                        "created_by": "server", "qa_state": "approved" if k == 0 else "pending"})
                reviews.append({"id": run_id, "calibration_id": 2 * run_id - 1,
                                "state": "approved", "reviewer": "qa", "created_at": at})
        for model, rows in ((Run, runs), (Calibration, calibrations),
                            (CalibrationReview, reviews)):
            for chunk in _chunks(rows):
                connection.execute(insert(model), chunk)
    if engine.dialect.name == "postgresql":
        with engine.connect() as connection:  # ids were given: move the sequences past them
            for table in ("stations", "devices", "runs", "calibrations", "calibration_reviews"):
                connection.exec_driver_sql(f"SELECT setval('{table}_id_seq', "
                                           f"(SELECT max(id) FROM {table}))")
            connection.exec_driver_sql("ANALYZE")
            connection.commit()


def percentile(values: list[float], fraction: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(fraction * (len(ordered) - 1))))]


def time_requests(client: TestClient, urls: list[str]) -> dict:
    latencies_ms = []
    for url in urls:
        start = time.perf_counter()
        client.get(url).raise_for_status()
        latencies_ms.append((time.perf_counter() - start) * 1000)
    return {"requests": len(urls), "median_ms": statistics.median(latencies_ms),
            "p95_ms": percentile(latencies_ms, 0.95), "max_ms": max(latencies_ms)}


def bench(db: str, units: int, runs_per_unit: int, work_dir: Path) -> dict:
    if db == "postgresql":
        with psycopg.connect(POSTGRES_ADMIN, autocommit=True) as connection:
            connection.execute("DROP DATABASE IF EXISTS wimucal_bench WITH (FORCE)")
            connection.execute("CREATE DATABASE wimucal_bench")
        url = POSTGRES_BENCH
    else:
        url = f"sqlite:///{work_dir / 'bench.db'}"
    app = create_app(Settings(database_url=url, data_dir=work_dir))
    start = time.perf_counter()
    build(app.state.engine, units, runs_per_unit)
    build_s = time.perf_counter() - start
    rng = random.Random(4)
    total_runs = units * runs_per_unit
    with app.state.session_factory() as session:  # reads need a token, as the puller's do
        _, api_token = tokens.create_token(session, "bench", "export", "bench")
        session.commit()
    with TestClient(app, headers={"Authorization": f"Bearer {api_token}"}) as client:
        client.get("/api/v1/devices/WIMU-00000")  # warm the pool and the caches
        history = time_requests(client, [f"/api/v1/devices/WIMU-{rng.randrange(units):05d}"
                                         for _ in range(REQUESTS)])
        pages = time_requests(client, [
            f"/api/v1/export/calibrations?limit=100&since="
            f"{export.encode_cursor(rng.randrange(total_runs - 100))}"
            for _ in range(REQUESTS)])
    app.state.engine.dispose()
    return {"db": db, "units": units, "runs_per_unit": runs_per_unit, "build_s": build_s,
            "history": history, "export_page_100": pages}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--units", type=int, default=10_000)
    parser.add_argument("--runs-per-unit", type=int, default=20)
    parser.add_argument("--db", choices=("sqlite", "postgresql"), action="append")
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory(prefix="wimucal-bench-") as tmp:
        for db in args.db or ["sqlite", "postgresql"]:
            results.append(bench(db, args.units, args.runs_per_unit, Path(tmp)))
    print(f"{'database':<11} {'build s':>8} {'query':<16} {'median ms':>10} {'p95 ms':>8} "
          f"{'max ms':>8}")
    for r in results:
        for name in ("history", "export_page_100"):
            q = r[name]
            print(f"{r['db']:<11} {r['build_s']:>8.1f} {name:<16} {q['median_ms']:>10.2f} "
                  f"{q['p95_ms']:>8.2f} {q['max_ms']:>8.2f}")
    out = ROOT / "bench" / "results" / "api.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                               "results": results}, indent=2) + "\n")
    print(f"written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
