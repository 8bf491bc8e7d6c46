"""Step tables against drift: the designed table against the paper's monotonic staircase.

`python -m bench steps [UNITS]` (default 200): the same simulated units (the simulator's
default truth, bias walk and temperature on; tests/app/calibration/montecarlo.py) run each
profile's step table (app/contracts/profiles.py: gyrfine, the paper's staircase; gyrdrift, the
same rates interleaved with returns to zero; gyrdesgn, the designed table, within gyrfine's
table time). Figures: the sensitivity's rms error against each run's true line and its stated
rms standard error, and the ratio staircase / designed (issue 12's goal: >= 2).
"""
from __future__ import annotations

import sys
import time

from app.contracts.profiles import get_profile
from bench.common import print_table, write_results
from tests.app.calibration.montecarlo import StepPlan, monte_carlo

DEFAULT_UNITS = 200
FIRST_SEED = 20_000
PROFILES = ("gyrfine", "gyrdrift", "gyrdesgn")


def main() -> int:
    units = int(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_UNITS
    seeds = range(FIRST_SEED, FIRST_SEED + units)
    rows = []
    started = time.perf_counter()
    for name in PROFILES:
        profile = get_profile(name)
        figures = monte_carlo(seeds, plan=StepPlan.of_profile(profile.steps()))["robust"]
        rows.append({"profile": name, "table_time_s": profile.table_time_s(), **figures})
    elapsed_s = time.perf_counter() - started
    print_table(rows, ["profile", "table_time_s", "sensitivity_rms_error",
                       "sensitivity_rms_stated", "sensitivity_ci95_coverage",
                       "offset_rms_error_lsb", "offset_ci95_coverage", "flagged"])
    by_name = {r["profile"]: r for r in rows}
    gain = (by_name["gyrfine"]["sensitivity_rms_error"]
            / by_name["gyrdesgn"]["sensitivity_rms_error"])
    path = write_results("steps", {"units": units, "first_seed": FIRST_SEED,
                                   "elapsed_s": elapsed_s, "profiles": rows,
                                   "staircase_over_designed_rms": gain})
    print(f"staircase / designed sensitivity rms error: {gain:.2f} ({units} units, "
          f"{elapsed_s:.0f} s) -> {path}")
    return 0 if gain >= 2 else 1


if __name__ == "__main__":
    sys.exit(main())
