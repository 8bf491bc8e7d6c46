"""Monte Carlo of the calibration engine against simulated truth, the acceptance set.

`python -m bench montecarlo [UNITS]` (default 400): the simulator's default truth (bias walk
and temperature on) and the white-noise world, on the paper's monotonic staircase
(tests/app/calibration/montecarlo.py: units, worlds, truth, figures). Issue 12's acceptance:
95 % intervals hold the true sensitivity in 93-97 % of units and the run-mean bias in >= 90 %
with the walk and temperature on; MSE/CRB <= 1.1 in the white-noise world.
"""
from __future__ import annotations

import sys
import time

from bench.common import print_table, write_results
from tests.app.calibration.montecarlo import monte_carlo

DEFAULT_UNITS = 400
# Seeds apart from the test's, so the bench is an independent sample.
FIRST_SEED = 10_000


def main() -> int:
    units = int(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_UNITS
    seeds = range(FIRST_SEED, FIRST_SEED + units)
    started = time.perf_counter()
    figures = {world: monte_carlo(seeds, world=world)["robust"] for world in ("drift", "white")}
    elapsed_s = time.perf_counter() - started
    columns = ["world", *figures["drift"].keys()]
    print_table([{"world": w, **f} for w, f in figures.items()], columns)
    path = write_results("montecarlo", {"units": units, "first_seed": FIRST_SEED,
                                        "elapsed_s": elapsed_s, "figures": figures})
    print(f"{units} units per world in {elapsed_s:.0f} s -> {path}")
    drift, white = figures["drift"], figures["white"]
    ok = (0.93 <= drift["sensitivity_ci95_coverage"] <= 0.97
          and drift["offset_ci95_coverage"] >= 0.90
          and white["sensitivity_mse_over_crb"] <= 1.1)
    print("acceptance: " + ("met" if ok else "NOT met"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
