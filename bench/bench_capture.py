"""Azimuth captures on a starved host: are the steps still cut where the controller said?

The capture cuts each step by the controller's reported program times mapped onto WIMU time
(agent/capture_timing.py). On a starved host both streams reach the agent late, in lumps;
a mapping that follows the late lumps cuts steps seconds off, and the azimuth integral
through them misses or doubles whole moves. This runs the azimuth profile on simulated
stations (ptys, the real MicroLynx and TinyOS drivers, the real Capture), several at once
in one process, beside busy loops that take the CPU, and integrates each run's z gyro with
the unit's true sensitivity and the zero offset of its first stop: the stops' errors are then
the bias's drift since (walk, temperature: a few degrees) plus any mis-cut step (tens of
degrees).

Run: .venv/bin/python -m bench capture [--runs 16] [--parallel 2] [--busy 4] [--time-scale 10]
     → table on stdout, JSON in bench/results/capture.json
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.capture import Capture, CaptureRequest  # noqa: E402
from agent.devices.base_station import TinyOsBaseStation  # noqa: E402
from agent.devices.microlynx import MicroLynx  # noqa: E402
from agent.sim.station import SimulatedStation  # noqa: E402
from agent.sim.wimu import UnitTruth  # noqa: E402
from app.calibration import azimuth_errors  # noqa: E402
from app.contracts.rundir import read_run_dir  # noqa: E402
from bench.common import print_table, write_results  # noqa: E402

CHANNEL = "gyro_z_440"
SAMPLE_RATE_HZ = 200.0
# A step end this far from the others' is mis-cut: a move takes it, a pause tolerates 1 s.
MISCUT_S = 0.25
# A stop this far off is a mis-cut step, not drift: the bias's drift over a 30 s run (the
# simulator's walk and temperature) was at most 3.2 degrees in 6 runs on a quiet host, and a
# mis-cut step misses tens of degrees of a move.
MISCUT_DEG = 10.0


def one_run(index: int, base: Path, time_scale: float) -> tuple[list[int], float]:
    """One azimuth capture: its steps' sample counts and its largest stop error [deg]."""
    truth = UnitTruth.from_seed(1000 + index, serial=f"BENCH-{index}")
    channel = truth.channels[CHANNEL]
    with SimulatedStation(truth, time_scale=time_scale, sample_rate_hz=SAMPLE_RATE_HZ,
                          noise_seed=index) as station:
        turntable = MicroLynx(station.turntable_path)
        turntable.open()
        base_station = TinyOsBaseStation(station.base_station_path)
        try:
            result = Capture(turntable, base_station, CaptureRequest("azimuth", truth.serial),
                             base / f"run{index}", sample_rate_hz=SAMPLE_RATE_HZ).run()
        finally:
            base_station.close()
            turntable.close()
    if result.outcome != "completed":
        return [], float("inf")
    run = read_run_dir(base / f"run{index}")
    stops = [s["stop_angle_deg"] for s in run.header["steps"]]
    column = run.channel_index(CHANNEL)
    # The zero offset at the run's first stop (the table at rest there; it holds the gyro's
    # g-sensitivity and temperature then), the sensitivity the unit's own.
    conversion = (float(np.mean(run.steps[0].codes[:, column])),
                  channel.sensitivity_lsb_per_unit)
    rows = azimuth_errors(run.steps, stops, column, conversion, conversion,
                          axis_sign=run.header["aligned_sign"])
    return [s.t_s.size for s in run.steps], max(abs(r["calibrated_error_deg"]) for r in rows)


def cut_errors_s(counts: list[list[int]]) -> np.ndarray:
    """Per run, how far its step ends lie from where most runs put them [s]: the pause steps
    tile the record, each from the middle of one pause to the middle of the next, so every
    inner step of a rightly cut run has the same length (the first and the last depend on
    when the program started and stopped)."""
    inner = np.array([c[1:-1] if len(c) == 6 else [0] * 4 for c in counts], dtype=float)
    return np.max(np.abs(inner - np.median(inner, axis=0)), axis=1) / SAMPLE_RATE_HZ


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=16)
    parser.add_argument("--parallel", type=int, default=2, help="captures at once")
    parser.add_argument("--busy", type=int, default=4, help="busy-loop processes beside them")
    parser.add_argument("--time-scale", type=float, default=10.0)
    args = parser.parse_args()
    busy = [subprocess.Popen(["sh", "-c", "while :; do :; done"]) for _ in range(args.busy)]
    try:
        with TemporaryDirectory() as tmp, ThreadPoolExecutor(args.parallel) as pool:
            results = list(pool.map(lambda i: one_run(i, Path(tmp), args.time_scale),
                                    range(args.runs)))
    finally:
        for process in busy:
            process.kill()
            process.wait()
    worst_deg = [w for _, w in results]
    cut_s = cut_errors_s([c for c, _ in results])
    row = {"runs": args.runs, "parallel": args.parallel, "busy loops": args.busy,
           "time scale": args.time_scale,
           f"cut within {MISCUT_S:g} s": int(np.sum(cut_s <= MISCUT_S)),
           "median cut error, s": round(float(np.median(cut_s)), 3),
           "max cut error, s": round(float(np.max(cut_s)), 3),
           f"stops within {MISCUT_DEG:g} deg": int(np.sum(np.array(worst_deg) < MISCUT_DEG)),
           "max stop error, deg": round(float(np.max(worst_deg)), 2)}
    print_table([row], list(row))
    path = write_results("capture", {**row, "worst_stop_deg": worst_deg,
                                     "cut_error_s": cut_s.tolist(),
                                     "step_samples": [c for c, _ in results]})
    print(f"JSON: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
