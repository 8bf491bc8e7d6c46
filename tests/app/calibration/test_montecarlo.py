"""Monte Carlo against simulated truth, the small set (the acceptance set: python -m bench
montecarlo, 200+ units per world, whose figures docs/calibration.md quotes).

Units, worlds and truth: tests/app/calibration/montecarlo.py. The default world is the
simulator's default truth (bias walk and temperature on); nothing here switches it off. With
UNITS units a 95 % coverage scatters by sqrt(0.05 * 0.95 / UNITS), about 3.4 %, so the bounds
here are the acceptance bounds widened by that; the bench holds the tight ones.
"""
import pytest

from tests.app.calibration.montecarlo import monte_carlo

UNITS = 40


@pytest.fixture(scope="module")
def drift():
    return monte_carlo(range(UNITS))["robust"]


@pytest.fixture(scope="module")
def white():
    return monte_carlo(range(UNITS), world="white")["robust"]


def test_intervals_hold_the_truth_with_walk_and_temperature_on(drift):
    assert 0.88 <= drift["sensitivity_ci95_coverage"] <= 1.0
    assert drift["offset_ci95_coverage"] >= 0.85


def test_stated_uncertainty_matches_the_errors_with_drift(drift):
    # Before issue 12 the stated sensitivity error was ~50x too small under drift.
    ratio = drift["sensitivity_rms_error"] / drift["sensitivity_rms_stated"]
    assert 0.6 <= ratio <= 1.6


def test_white_noise_fit_sits_at_the_cramer_rao_bound(white):
    assert white["sensitivity_mse_over_crb"] <= 1.3
    assert white["range_ends_within_one_step"] >= 0.95
