"""Monte Carlo against simulated truth, the small set (the large one: python -m bench montecarlo).

Figures are over units drawn from fixed seeds (tests/app/calibration/montecarlo.py says what
"truth" means). With 200 units the MSE/CRB estimate itself scatters by about 0.1, so the bound
here is checked with that allowance; the bench's 2000 units give the figure to report.
"""
import pytest

from tests.app.calibration.montecarlo import monte_carlo

UNITS = 200


@pytest.fixture(scope="module")
def figures():
    return monte_carlo(range(UNITS))


def test_robust_method_sits_at_the_cramer_rao_bound(figures):
    robust = figures["robust"]
    assert robust["offset_mse_over_crb"] <= 1.2
    assert robust["sensitivity_mse_over_crb"] <= 1.2


def test_robust_range_ends_within_one_step_of_the_truth(figures):
    assert figures["robust"]["range_ends_within_one_step"] >= 0.99


def test_confidence_intervals_cover_the_truth(figures):
    # binomial scatter of a 95 % coverage over 200 units is 1.5 %: 93-97 % is +-1.3 of it
    assert 0.925 <= figures["robust"]["offset_ci95_coverage"] <= 0.975
    assert 0.925 <= figures["robust"]["sensitivity_ci95_coverage"] <= 0.975


def test_the_papers_slope_method_side_by_side(figures):
    robust, slope = figures["robust"], figures["slope"]
    assert slope["units"] == robust["units"]
    # Given its range, either fit is efficient (MSE/CRB against the line over the steps it
    # chose); the slope rule fails in choosing: it lets clipped and nonlinear steps in, which
    # shows against the line over the true range and in the range ends.
    assert (slope["sensitivity_true_range_mse_over_crb"]
            > 10 * robust["sensitivity_true_range_mse_over_crb"])
    assert slope["offset_true_range_mse_over_crb"] > 5 * robust["offset_true_range_mse_over_crb"]
    assert slope["range_ends_within_one_step"] < 0.6
