"""Engine speed on the issue's reference run: 51 steps x 600 samples x 13 channels.

Measures (medians over repeats) the engine's computation on a RunData already in memory
(calibrate_run over every gyro channel of a rate run) and loading the run directory from disk
(app.contracts.rundir.read_run_dir). Targets: engine < 50 ms, load < 500 ms.
"""
from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from agent.sim.wimu import SensorModel, UnitTruth, kinematics
from app.calibration import calibrate_run
from app.contracts.channels import CHANNELS
from app.contracts.orientation import Mount
from app.contracts.rundir import RunDirWriter, read_run_dir
from bench.common import print_table, write_results

STEPS, SAMPLES, SAMPLE_RATE_HZ = 51, 600, 200.0
REPEATS = 15
ENGINE_TARGET_S, LOAD_TARGET_S = 0.050, 0.500


def write_reference_run(path: Path) -> None:
    """The gyrtst2p shape: 51 steps from -2500 to +2500 deg/s, 600 samples each."""
    model = SensorModel(UnitTruth.from_seed(1), SAMPLE_RATE_HZ, seed=1)
    writer = RunDirWriter(path, {
        "stimulus": "rate", "device_serial": "BENCH", "sample_rate_hz": SAMPLE_RATE_HZ,
        "aligned_axis": "z", "aligned_sign": 1, "radius_m": None, "centripetal_sign": None,
        "channels": [{"name": n, "kind": k, "unit": u} for n, k, u in CHANNELS]})
    for index, rate in enumerate(np.linspace(-2500.0, 2500.0, STEPS)):
        t_s = index * 4.0 + np.arange(SAMPLES) / SAMPLE_RATE_HZ
        omega, force, field = kinematics(Mount.parse("+z"), 0.0, 0.0, np.zeros(SAMPLES),
                                         np.full(SAMPLES, rate), np.zeros(SAMPLES))
        codes = model.sample(t_s, omega, force, field, np.full(SAMPLES, 25.0))
        writer.write_step(index, float(rate), t_s, np.full(SAMPLES, rate), codes)


def median_s(action) -> float:
    times = []
    for _ in range(REPEATS):
        started = time.perf_counter()
        action()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run"
        write_reference_run(path)
        load_s = median_s(lambda: read_run_dir(path))
        run = read_run_dir(path)
    channels = len(calibrate_run(run))
    engine_s = median_s(lambda: calibrate_run(run))
    rows = [{"measure": "engine (calibrate_run)", "median_ms": engine_s * 1e3,
             "target_ms": ENGINE_TARGET_S * 1e3, "met": engine_s < ENGINE_TARGET_S},
            {"measure": "load (read_run_dir)", "median_ms": load_s * 1e3,
             "target_ms": LOAD_TARGET_S * 1e3, "met": load_s < LOAD_TARGET_S}]
    print_table(rows, ["measure", "median_ms", "target_ms", "met"])
    print(f"{STEPS} steps x {SAMPLES} samples x {len(CHANNELS)} channels; engine calibrated "
          f"{channels} gyro channels; medians of {REPEATS}")
    write_results("engine", {"steps": STEPS, "samples": SAMPLES, "channels": len(CHANNELS),
                             "calibrated_channels": channels, "repeats": REPEATS,
                             "engine_median_s": engine_s, "load_median_s": load_s})
    return 0 if all(r["met"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
