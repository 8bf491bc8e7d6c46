"""The unit model: Monte Carlo figures, imucal side by side, plan table time, joint-fit time.

`python -m bench unit [UNITS] [FERRARIS_UNITS]` (defaults 400 and 50), on seeds apart from the
test's 0..199:
- the Monte Carlo of tests/app/calibration/unit_montecarlo.py (whole plan, every effect on);
- imucal's Ferraris calibration and ours on the same recordings (bench/ferraris.py): scale and
  misalignment rms errors against the truth, their ratio, and the bound on that ratio (our
  stated GLS standard errors over imucal's errors: for the accelerometer both methods are
  limited by the bias walk during each re-mount, which no estimator sees);
- the plan's table time (app.contracts.plan: ramps, settling, dwells; re-mounting excluded);
- the joint fit of a whole unit: fit_unit on the plan's runs in memory (everything: the
  step statistics of every 1 s window of every channel, the walking-bias GLS of every
  output, flags, the magnetometer), median of REPEATS, wall clock and CPU time, and the step
  statistics alone.
Targets (issue 11): misalignment <= 2e-4 rms with 93-97 % coverage, (1,1,1) rate error
< 0.05 % (rms over units; K and M alone for every unit), up/down biases within 3 sigma,
accelerometer bias within 1 mg, |B| within 0.5 %, our scale and misalignment errors at most
half of imucal's (the gyros; the accelerometer's ratio and its bound are reported), plan
<= 20 min, fit_unit < 200 ms of CPU time.
"""
from __future__ import annotations

import statistics
import sys
import time

from app.calibration.unit import fit_unit
from app.calibration.unit.steps import run_steps, started_at_s
from app.contracts.plan import PLANS
from bench.common import print_table, write_results
from bench.ferraris import compare, rms
from tests.app.calibration.unit_montecarlo import (
    DEVICE_MODEL,
    make_unit,
    monte_carlo,
    records_for,
    simulate_plan,
)

DEFAULT_UNITS, DEFAULT_FERRARIS_UNITS = 400, 50
FIRST_SEED = 20_000
REPEATS = 15
FIT_TARGET_S, TABLE_TARGET_S = 0.200, 20 * 60.0


def fit_time_s() -> dict[str, float]:
    """Medians of the whole fit_unit and of its step statistics alone (steps.run_steps per
    run), wall clock and this process's CPU time (on a shared box the wall clock includes
    other processes' turns; the CPU time is the fit's own work)."""
    sim = simulate_plan(make_unit(FIRST_SEED), FIRST_SEED)
    records = records_for(sim.runs)
    origin_s = started_at_s(sim.runs[0])
    times: dict[str, list[float]] = {k: [] for k in ("whole", "whole_cpu", "steps",
                                                     "steps_cpu")}
    for _ in range(REPEATS):
        for key, work in (("whole", lambda: fit_unit(sim.runs, records)),
                          ("steps", lambda: [run_steps(r, origin_s) for r in sim.runs])):
            wall, cpu = time.perf_counter(), time.process_time()
            work()
            times[key].append(time.perf_counter() - wall)
            times[f"{key}_cpu"].append(time.process_time() - cpu)
    return {key: statistics.median(values) for key, values in times.items()}


def main() -> int:
    units = int(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_UNITS
    ferraris_units = int(sys.argv[2]) if len(sys.argv) > 2 else DEFAULT_FERRARIS_UNITS
    started = time.perf_counter()
    figures = monte_carlo(range(FIRST_SEED, FIRST_SEED + units))
    mc_s = time.perf_counter() - started
    rows = [{"sensor": s, **figures[s]} for s in ("gyro_440", "gyro_2000", "acc")]
    columns = sorted({k for r in rows for k in r}, key=lambda k: (k != "sensor", k))
    print_table([{c: r.get(c, "-") for c in columns} for r in rows], columns)
    scalars = {k: v for k, v in figures.items() if not isinstance(v, dict)}
    print_table([scalars], list(scalars))

    results = [compare(seed) for seed in range(FIRST_SEED, FIRST_SEED + ferraris_units)]
    side = []
    for sensor in ("gyro_440", "gyro_2000", "acc"):
        row: dict = {"sensor": sensor}
        for who in ("imucal", "wimucal"):
            row[f"{who}_scale_rms"] = rms([r[who][sensor][0] for r in results])
            row[f"{who}_misalignment_rms"] = rms([r[who][sensor][1] for r in results])
        row["scale_ratio"] = row["wimucal_scale_rms"] / row["imucal_scale_rms"]
        row["misalignment_ratio"] = (row["wimucal_misalignment_rms"]
                                     / row["imucal_misalignment_rms"])
        # The best ratio these data allow: our stated (GLS) standard errors over imucal's
        # errors. Where it exceeds 0.5, no linear unbiased estimator reaches the goal.
        row["bound_scale_ratio"] = rms([r["stated"][sensor][0] for r in results]) \
            / row["imucal_scale_rms"]
        row["bound_misalignment_ratio"] = rms([r["stated"][sensor][1] for r in results]) \
            / row["imucal_misalignment_rms"]
        side.append(row)
    print_table(side, list(side[0]))

    plan = PLANS[DEVICE_MODEL]
    table_s = plan.table_time_s()
    fit = fit_time_s()
    print_table([{"plan": plan.name, "runs": len(plan.runs()), "table_time_min": table_s / 60,
                  "fit_unit_ms": 1000 * fit["whole"], "fit_unit_cpu_ms": 1000 * fit["whole_cpu"],
                  "step_statistics_ms": 1000 * fit["steps"],
                  "step_statistics_cpu_ms": 1000 * fit["steps_cpu"]}],
                ["plan", "runs", "table_time_min", "fit_unit_ms", "fit_unit_cpu_ms",
                 "step_statistics_ms", "step_statistics_cpu_ms"])
    path = write_results("unit", {
        "units": units, "ferraris_units": ferraris_units, "first_seed": FIRST_SEED,
        "montecarlo_elapsed_s": mc_s, "figures": figures, "imucal_side_by_side": side,
        "plan": plan.name, "plan_table_time_s": table_s, "fit_unit_median_s": fit["whole"],
        "fit_unit_cpu_median_s": fit["whole_cpu"], "step_statistics_median_s": fit["steps"],
        "step_statistics_cpu_median_s": fit["steps_cpu"]})
    print(f"-> {path}")
    gyros = [figures[s] for s in ("gyro_440", "gyro_2000")]
    ok = (all(g["misalignment_rms"] <= 2e-4 and 0.93 <= g["misalignment_ci95_coverage"] <= 0.97
              and g["rate_111_error_pct_rms"] < 0.05 for g in gyros)
          and figures["up_down_within_3_sigma"] >= 0.99
          and figures["acc_bias_error_mg_max"] <= 1.0 and figures["field_spread_pct_max"] <= 0.5
          and all(r["scale_ratio"] <= 0.5 and r["misalignment_ratio"] <= 0.5
                  for r in side if r["sensor"] != "acc")
          and all(g["rate_111_linear_error_pct_max"] < 0.05 for g in gyros)
          and table_s <= TABLE_TARGET_S and fit["whole_cpu"] < FIT_TARGET_S)
    print("acceptance (gyros against imucal; the accelerometer's ratio is reported): "
          + ("met" if ok else "NOT met"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
