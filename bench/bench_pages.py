"""Server-side render time of every browser page with 10,000 units stored.

Issue 5 asks for pages under 200 ms with 10,000 units. The store is bench_api's (10,000 units
x 20 runs, two gyro calibrations per run, one approved), plus a few runs given a real profile
snapshot, engine-shaped results and "running" status, so the dashboard's runs in progress, the
live page and the run detail have real work to do. Each page is requested through the whole
app (routing, queries, templates, plotly figures) with the in-process ASGI transport, so the
figure is the server's time, without a network or a browser.

Run: .venv/bin/python bench/bench_pages.py [--units N] [--runs-per-unit M] [--db sqlite|postgresql]
     -> table on stdout, JSON in bench/results/pages.json.
"""
from __future__ import annotations

import argparse
import json
import platform
import random
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import psycopg  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402
from sqlalchemy import update  # noqa: E402

from app.contracts.profiles import PROFILES  # noqa: E402
from app.main import create_app  # noqa: E402
from app.models import Calibration, Run  # noqa: E402
from app.services import users  # noqa: E402
from app.settings import Settings  # noqa: E402
from bench.bench_api import POSTGRES_ADMIN, POSTGRES_BENCH, build, time_requests  # noqa: E402

REQUESTS_PER_PAGE = 60
RUNNING_RUNS = 4
BUDGET_MS = 200.0
# Pages need a login: the bench reads them as a QA user, whose pages show the review forms.
READER, READER_PASSWORD = "bench-qa", "bench reads every page"


def engine_result(channel: str, offset_lsb: float, sensitivity: float) -> dict:
    """A calibration record shaped like ChannelCalibration.to_dict(), for the quick profile."""
    rates = [0.0, -300.0, -200.0, -100.0, 100.0, 200.0, 300.0, 0.0]
    steps = [{"index": i, "stimulus": r, "mean_lsb": offset_lsb + sensitivity * r,
              "std_lsb": 0.7, "stderr_lsb": 0.05, "n": 200, "glitches": 0,
              "saturated": False, "residual_lsb": 0.01 * (-1) ** i, "used": True,
              "excluded_reason": None} for i, r in enumerate(rates)]
    return {"channel": channel, "unit": "deg/s", "kind": "gyroscope", "stimulus": "rate",
            "role": "aligned", "zero_offset_lsb": offset_lsb, "zero_offset_stderr": 0.02,
            "sensitivity": sensitivity, "sensitivity_stderr": 0.0001, "range_min": -300.0,
            "range_max": 300.0, "nonlinearity_pct_fs": 0.01, "asymmetry_pct": -0.02,
            "asymmetry_stderr": 0.007, "chi2": 6.0, "dof": 6, "n_steps_used": 8,
            "steps_excluded": [], "steps": steps, "bias": None, "noise": None}


def make_realistic(engine, run_ids: list[int], running_ids: list[int]) -> None:
    quick = PROFILES["quick"].as_dict()
    snapshot = {**quick, "radius_m": None}
    with engine.begin() as connection:
        connection.execute(update(Run).where(Run.id.in_(run_ids + running_ids))
                           .values(profile_snapshot=snapshot))
        connection.execute(update(Run).where(Run.id.in_(running_ids))
                           .values(status="running", finished_at=None))
        for run_id in run_ids:
            for channel, sensitivity in (("gyro_z_440", 3.66), ("gyro_z_2000", 0.81)):
                connection.execute(update(Calibration).where(
                    Calibration.run_id == run_id, Calibration.channel == channel)
                    .values(result=engine_result(channel, 2218.6, sensitivity)))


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
    total_runs = units * runs_per_unit
    rng = random.Random(5)
    detail_runs = rng.sample(range(1, total_runs - RUNNING_RUNS), 20)
    running = list(range(total_runs - RUNNING_RUNS + 1, total_runs + 1))
    make_realistic(app.state.engine, detail_runs, running)
    build_s = time.perf_counter() - start

    def serials(n):
        return [f"WIMU-{rng.randrange(units):05d}" for _ in range(n)]

    pages = {
        "dashboard": ["/"] * REQUESTS_PER_PAGE,
        "start form": ["/runs/new"] * REQUESTS_PER_PAGE,
        "device": [f"/devices/{s}" for s in serials(REQUESTS_PER_PAGE)],
        "run detail": [f"/runs/{rng.choice(detail_runs)}" for _ in range(REQUESTS_PER_PAGE)],
        "live (finished run)": [f"/runs/{rng.choice(detail_runs)}/live"
                                for _ in range(REQUESTS_PER_PAGE)],
        "search (partial serial)": [f"/devices?serial={s[:8]}"
                                    for s in serials(REQUESTS_PER_PAGE)],
        "stations": ["/stations"] * REQUESTS_PER_PAGE,
        "profiles": ["/profiles"] * REQUESTS_PER_PAGE,
        "limits": ["/limits"] * REQUESTS_PER_PAGE,
        "download csv": [f"/runs/{rng.choice(detail_runs)}/download/csv"
                         for _ in range(REQUESTS_PER_PAGE)],
    }
    results = {}
    with app.state.session_factory() as session:
        users.create_user(session, READER, "qa", READER_PASSWORD)
        session.commit()
    with TestClient(app) as client:
        client.post("/login", data={"username": READER, "password": READER_PASSWORD},
                    headers={"Accept": "application/json"}).raise_for_status()
        client.follow_redirects = False  # a page answered by the login form must fail
        for urls in pages.values():
            client.get(urls[0])  # warm templates, the pool and the caches
        for name, urls in pages.items():
            results[name] = time_requests(client, urls)
    app.state.engine.dispose()
    return {"db": db, "units": units, "runs_per_unit": runs_per_unit, "build_s": build_s,
            "pages": results}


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
    print(f"{'database':<11} {'page':<24} {'median ms':>10} {'p95 ms':>8} {'max ms':>8}  "
          f"under {BUDGET_MS:g} ms (p95)")
    for r in results:
        for name, q in r["pages"].items():
            verdict = "yes" if q["p95_ms"] < BUDGET_MS else "NO"
            print(f"{r['db']:<11} {name:<24} {q['median_ms']:>10.2f} {q['p95_ms']:>8.2f} "
                  f"{q['max_ms']:>8.2f}  {verdict}")
    out = ROOT / "bench" / "results" / "pages.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.platform(), "python": platform.python_version(),
                               "results": results}, indent=2) + "\n")
    print(f"written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
