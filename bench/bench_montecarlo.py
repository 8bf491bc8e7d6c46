"""Monte Carlo of the calibration engine against simulated truth, the large set.

`python -m bench montecarlo [UNITS]` (default 2000): the robust and the paper's slope method
on the same units (tests/app/calibration/montecarlo.py: units, truth, figures).
"""
from __future__ import annotations

import sys
import time

from bench.common import print_table, write_results
from tests.app.calibration.montecarlo import monte_carlo

DEFAULT_UNITS = 2000
# Seeds apart from the test's 0..199, so the bench is an independent sample.
FIRST_SEED = 10_000


def main() -> int:
    units = int(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_UNITS
    started = time.perf_counter()
    figures = monte_carlo(range(FIRST_SEED, FIRST_SEED + units))
    elapsed_s = time.perf_counter() - started
    columns = ["method", *figures["robust"].keys()]
    print_table([{"method": m, **f} for m, f in figures.items()], columns)
    path = write_results("montecarlo", {"units": units, "first_seed": FIRST_SEED,
                                        "elapsed_s": elapsed_s, "figures": figures})
    print(f"{units} units in {elapsed_s:.0f} s -> {path}")
    robust = figures["robust"]
    ok = (robust["offset_mse_over_crb"] <= 1.2 and robust["sensitivity_mse_over_crb"] <= 1.2
          and robust["range_ends_within_one_step"] >= 0.99
          and 0.93 <= robust["offset_ci95_coverage"] <= 0.97
          and 0.93 <= robust["sensitivity_ci95_coverage"] <= 0.97)
    print("acceptance (robust): " + ("met" if ok else "NOT met"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
