"""Monte Carlo of the unit model over 200 simulated units, every realistic effect on.

Units, truth and figures: tests/app/calibration/unit_montecarlo.py (the bench runs more units
on other seeds: `python -m bench unit`). The thresholds are issue 11's "Done when".
"""
from __future__ import annotations

from tests.app.calibration.unit_montecarlo import monte_carlo

UNITS = 200


def test_the_unit_model_meets_its_claims_on_200_units():
    figures = monte_carlo(range(UNITS))
    for sensor in ("gyro_440", "gyro_2000"):
        gyro = figures[sensor]
        assert gyro["misalignment_rms"] <= 2e-4, figures
        assert 0.93 <= gyro["misalignment_ci95_coverage"] <= 0.97, figures
        # rms over units: the worst unit is ~0.08 % (its bias at the plan's end is known only
        # to the walk's ~0.1 lsb; docs/calibration.md).
        assert gyro["rate_111_error_pct_rms"] < 0.05, figures
        assert gyro["rate_111_pm_error_pct_rms"] < 0.05, figures
    assert 0.93 <= figures["acc"]["misalignment_ci95_coverage"] <= 0.97, figures
    assert figures["up_down_within_3_sigma"] >= 0.99, figures
    assert figures["acc_bias_error_mg_max"] <= 1.0, figures
    assert figures["field_spread_pct_max"] <= 0.5, figures
