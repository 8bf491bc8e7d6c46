"""`wimucal backup` on a lab-sized SQLite database: how long it takes, and whether the server's
writers wait for it.

The database is built through the server's own services (runs.store_step: samples compressed
as the server stores them): RUNS runs of STEPS steps of SAMPLES x 13 channels, a gyrtst2p-like
run each (52 steps of 3 s at 200 Hz). Then, in one process and one run of the bench:
- the backup (app.services.backup.make_backup, what `wimucal backup` calls), REPEATS times:
  median seconds and MB/s;
- a writer storing one step per commit (one agent streaming) into another run, its commit
  latency measured twice side by side: while idle, and while a backup runs. WAL mode is what
  should keep the second like the first: the backup holds a read snapshot, never the write lock.

Run: .venv/bin/python -m bench backup [--runs 50] [--steps 52] [--samples 600] [--repeats 3]
     → table on stdout, JSON in bench/results/backup.json
"""
from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from app.contracts.channels import CHANNELS  # noqa: E402
from app.db import make_engine, make_session_factory, upgrade_database  # noqa: E402
from app.services import profiles, runs, stations  # noqa: E402
from app.services.backup import make_backup  # noqa: E402
from app.settings import Settings  # noqa: E402
from bench.common import print_table, write_results  # noqa: E402

SAMPLE_RATE_HZ = 200.0
# How long each writer measurement lasts; during it, backups run back to back.
WRITER_WINDOW_S = 3.0


def _header(serial: str) -> dict:
    return {"format": "wimucal-run/1", "device_serial": serial, "device_model": "bench",
            "stimulus": "rate", "radius_m": None, "centripetal_sign": None,
            "sample_rate_hz": SAMPLE_RATE_HZ, "orientation": "+z", "profile": "gyrtst2p",
            "channels": [{"name": n, "kind": k, "unit": u} for n, k, u in CHANNELS],
            "steps": []}


def _step(rng: np.random.Generator, index: int, n_samples: int) -> dict:
    rate_dps = float(100 * (index - 26))
    codes = 2212 + 3.7 * rate_dps * (np.arange(len(CHANNELS)) == 5) + \
        rng.normal(0.0, 2.0, (n_samples, len(CHANNELS)))
    return {"index": index, "commanded_rate_dps": rate_dps,
            "t_s": np.arange(n_samples) / SAMPLE_RATE_HZ,
            "table_rate_dps": rate_dps + rng.normal(0.0, 0.05, n_samples),
            "codes": np.rint(codes).astype(np.int64)}


def _new_run(session, serial: str) -> int:
    run = runs.create_run(session, station_name="bench", device_serial=serial,
                          profile_name="gyrtst2p", orientation="+z", radius_m=None,
                          operator="bench", kind="calibration")
    runs.mark_started(session, run.id, _header(serial))
    return run.id


def build(settings: Settings, n_runs: int, n_steps: int, n_samples: int):
    upgrade_database(settings.database_url)
    engine = make_engine(settings.database_url)
    factory = make_session_factory(engine)
    rng = np.random.default_rng(1)
    with factory() as session:
        profiles.sync_profiles(session)
        stations.create_station(session, "bench")
        session.commit()
        for r in range(n_runs):
            run_id = _new_run(session, f"BENCH{r:05d}")
            for index in range(n_steps):
                runs.store_step(session, run_id, **_step(rng, index, n_samples))
            runs.finish_run(session, run_id, "completed", None)
            session.commit()
    return engine, factory


def writer_latencies_s(factory, steps: list[dict], run_id: int, stop: threading.Event,
                       out: list[float]) -> None:
    """Store steps one commit each until told to stop (or out of steps)."""
    for step in steps:
        if stop.is_set():
            return
        started = time.perf_counter()
        with factory() as session:
            runs.store_step(session, run_id, **step)
            session.commit()
        out.append(time.perf_counter() - started)


def measure_writer(factory, rng, n_samples: int, serial: str, during=None) -> list[float]:
    """Commit latencies of one streaming writer, alone or while `during()` runs."""
    with factory() as session:
        run_id = _new_run(session, serial)
        session.commit()
    steps = [_step(rng, i, n_samples) for i in range(2000)]
    latencies: list[float] = []
    stop = threading.Event()
    thread = threading.Thread(target=writer_latencies_s,
                              args=(factory, steps, run_id, stop, latencies))
    thread.start()
    while len(latencies) < 3:  # the writer is under way before the window opens
        time.sleep(0.01)
    deadline_s = time.perf_counter() + WRITER_WINDOW_S
    if during is None:
        time.sleep(WRITER_WINDOW_S)
    else:
        while time.perf_counter() < deadline_s:
            during()
    stop.set()
    thread.join()
    return latencies


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--steps", type=int, default=52)
    parser.add_argument("--samples", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="wimucal-bench-backup-"))
    try:
        settings = Settings(data_dir=root / "data")
        built_s = time.perf_counter()
        engine, factory = build(settings, args.runs, args.steps, args.samples)
        built_s = time.perf_counter() - built_s
        db_mb = (settings.data_dir / "wimucal.db").stat().st_size / 1e6
        backup_s = []
        for i in range(args.repeats):
            started = time.perf_counter()
            make_backup(settings, root / f"backup-{i}")
            backup_s.append(time.perf_counter() - started)
        rng = np.random.default_rng(2)
        idle = measure_writer(factory, rng, args.samples, "IDLE")
        overlapping: list[int] = []

        def one_backup() -> None:
            make_backup(settings, root / f"backup-during-{len(overlapping)}")
            overlapping.append(1)

        during = measure_writer(factory, rng, args.samples, "DURING", during=one_backup)
        engine.dispose()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    median_backup_s = statistics.median(backup_s)
    rows = [{"what": "backup", "n": len(backup_s), "median_ms": 1e3 * median_backup_s,
             "max_ms": 1e3 * max(backup_s), "MB_per_s": db_mb / median_backup_s},
            {"what": "commit, idle", "n": len(idle), "median_ms": 1e3 * statistics.median(idle),
             "max_ms": 1e3 * max(idle), "MB_per_s": "-"},
            {"what": f"commit, during {len(overlapping)} backups", "n": len(during),
             "median_ms": 1e3 * statistics.median(during), "max_ms": 1e3 * max(during),
             "MB_per_s": "-"}]
    print(f"database: {args.runs} runs x {args.steps} steps x {args.samples} samples = "
          f"{db_mb:.1f} MB (built in {built_s:.1f} s)")
    print_table(rows, ["what", "n", "median_ms", "max_ms", "MB_per_s"])
    path = write_results("backup", {
        "runs": args.runs, "steps": args.steps, "samples": args.samples, "database_mb": db_mb,
        "backup_s": backup_s, "commit_idle_s": idle, "commit_during_backup_s": during,
        "rows": rows})
    print(f"results: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
