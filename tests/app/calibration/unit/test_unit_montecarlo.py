"""Monte Carlo of the unit model over 60 simulated units, every realistic effect on.

Units, truth and figures: tests/app/calibration/unit_montecarlo.py. The thresholds are issue
11's "Done when". 60 units (~1.3 s each) keep the suite short; the bench checks the same
figures on 200 units and other seeds (`python -m bench unit 200 50`). The coverage band
0.93-0.97 is then about the 95 % binomial band of 60 units x 6 misalignments; the seeds are
fixed, so the test gives the same answer every run.
"""
from __future__ import annotations

import pytest

from tests.app.calibration.unit_montecarlo import monte_carlo

UNITS = 60
# ~1.3 s of simulation and fit per unit on a quiet core; a loaded 2-core box takes minutes
# more than the suite's default 300 s.
TIMEOUT_S = 900


@pytest.mark.timeout(TIMEOUT_S)
def test_the_unit_model_meets_its_claims_on_60_units():
    figures = monte_carlo(range(UNITS))
    for sensor in ("gyro_440", "gyro_2000"):
        gyro = figures[sensor]
        assert gyro["misalignment_rms"] <= 2e-4, figures
        assert 0.93 <= gyro["misalignment_ci95_coverage"] <= 0.97, figures
        # The (1,1,1) rotation: rms over units. The worst unit's figure is not held to 0.05 %:
        # its g-sensitivity and bias are known only to the walk across the re-mounts, and its
        # cubic is beyond a linear model (docs/calibration.md). K and M alone hold it for
        # every unit.
        assert gyro["rate_111_error_pct_rms"] < 0.05, figures
        assert gyro["rate_111_pm_error_pct_rms"] < 0.05, figures
        assert gyro["rate_111_linear_error_pct_max"] < 0.05, figures
    assert 0.93 <= figures["acc"]["misalignment_ci95_coverage"] <= 0.97, figures
    assert figures["up_down_within_3_sigma"] >= 0.99, figures
    assert figures["acc_bias_error_mg_max"] <= 1.0, figures
    assert figures["field_spread_pct_max"] <= 0.5, figures
