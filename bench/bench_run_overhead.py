"""A run's wall time against the sum of its commanded ramp, settle and dwell times.

Goal (issue 2): overhead under 1 %. The realistic case is the paper's own 5-minute test,
gyrtst2p, at x10; the short quick profile shows the fixed per-run cost. A SimulatedStation
runs each profile at each time scale;
the capture (real drivers, real ptys) is timed from Capture.run() entry to return, so the
overhead includes discarding the port's backlog, EXEC, following every status line, writing
every step file, waiting for the last samples and stopping the table. The commanded time is
computed from the profile's step table and the controller's own ACCL, DECL and SETTLE (read
with PRINT), divided by the time scale.

Run: .venv/bin/python -m bench run_overhead [--profiles quick gyrfine gyrtst2p]
     [--time-scales 10 50] [--repeats 3]  → table on stdout, JSON in bench/results/run_overhead.json
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.capture import Capture, CaptureRequest  # noqa: E402
from agent.devices.base_station import TinyOsBaseStation  # noqa: E402
from agent.devices.microlynx import MicroLynx  # noqa: E402
from agent.sim.station import SimulatedStation  # noqa: E402
from agent.sim.wimu import UnitTruth  # noqa: E402
from app.contracts.profiles import get_profile  # noqa: E402
from bench.common import print_table, write_results  # noqa: E402

GOAL_OVERHEAD_PCT = 1.0


def ramp_s(from_dps: float, to_dps: float, accel_dps2: float, decel_dps2: float) -> float:
    """Time of the controller's ramp; through zero it decelerates, then accelerates."""
    if from_dps * to_dps < 0:
        return abs(from_dps) / decel_dps2 + abs(to_dps) / accel_dps2
    slowing = abs(to_dps) < abs(from_dps)
    return abs(to_dps - from_dps) / (decel_dps2 if slowing else accel_dps2)


def commanded_sim_s(profile_name: str, accel_dps2: float, decel_dps2: float,
                    settle_s: float) -> float:
    rate_dps, total_s = 0.0, 0.0
    for step in get_profile(profile_name).steps():
        total_s += ramp_s(rate_dps, step.commanded_rate_dps, accel_dps2, decel_dps2)
        total_s += settle_s + step.dwell_s
        rate_dps = step.commanded_rate_dps
    return total_s + ramp_s(rate_dps, 0.0, accel_dps2, decel_dps2)


def one_run(profile_name: str, time_scale: float) -> dict:
    with SimulatedStation(UnitTruth.from_seed(1), time_scale=time_scale) as station:
        turntable = MicroLynx(station.turntable_path)
        turntable.open()
        base_station = TinyOsBaseStation(station.base_station_path)
        try:
            controller = {name: float(turntable.print_value(name))
                          for name in ("ACCL", "DECL", "SETTLE")}
            expected_wall_s = commanded_sim_s(profile_name, controller["ACCL"],
                                              controller["DECL"],
                                              controller["SETTLE"]) / time_scale
            with tempfile.TemporaryDirectory() as run_dir:
                capture = Capture(turntable, base_station, CaptureRequest(profile_name, "BENCH"),
                                  Path(run_dir) / "run")
                started_s = time.perf_counter()
                result = capture.run()
                wall_s = time.perf_counter() - started_s
        finally:
            turntable.close()
            base_station.close()
    if result.outcome != "completed":
        raise RuntimeError(f"{profile_name} at x{time_scale:g}: {result.outcome} "
                           f"({result.reason})")
    return {"expected_wall_s": expected_wall_s, "wall_s": wall_s,
            "overhead_pct": 100.0 * (wall_s / expected_wall_s - 1.0)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profiles", nargs="+", default=["quick", "gyrfine", "gyrtst2p"])
    parser.add_argument("--time-scales", nargs="+", type=float, default=[10.0, 50.0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rows = []
    for profile_name in args.profiles:
        for time_scale in args.time_scales:
            runs = []
            for _ in range(args.repeats):
                runs.append(one_run(profile_name, time_scale))
                print(f"{profile_name} x{time_scale:g}: {runs[-1]['overhead_pct']:.2f} % "
                      "overhead", file=sys.stderr, flush=True)
            rows.append({
                "profile": profile_name, "time_scale": time_scale, "runs": len(runs),
                "expected_wall_s": runs[0]["expected_wall_s"],
                "median_wall_s": statistics.median(r["wall_s"] for r in runs),
                "median_overhead_pct": statistics.median(r["overhead_pct"] for r in runs),
                "max_overhead_pct": max(r["overhead_pct"] for r in runs),
                "overhead_pct_each": [round(r["overhead_pct"], 3) for r in runs],
            })
    print_table(rows, ["profile", "time_scale", "runs", "expected_wall_s", "median_wall_s",
                       "median_overhead_pct", "max_overhead_pct"])
    path = write_results("run_overhead", {"goal_overhead_pct": GOAL_OVERHEAD_PCT,
                                          "results": rows})
    print(f"results: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
