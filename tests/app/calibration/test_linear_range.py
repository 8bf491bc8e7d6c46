"""The linear-range rules on small hand-made sweeps."""
import numpy as np
import pytest

from app.calibration.linear_range import (
    OUTSIDE,
    SATURATED,
    robust_linear_range,
    slope_threshold_range,
)

X = np.arange(-10.0, 11.0)  # 21 steps


def sweep(cubic=0.0, clip=None, outlier=None, noise_lsb=0.05, seed=0):
    rng = np.random.default_rng(seed)
    y = 2000.0 + 10.0 * X + cubic * X ** 3 + rng.normal(0, noise_lsb, X.size)
    saturated = np.zeros(X.size, dtype=bool)
    if clip is not None:
        saturated = y > clip
        y = np.minimum(y, clip)
    if outlier is not None:
        y[outlier] += 5.0
    return y, np.full(X.size, 0.05), saturated


@pytest.mark.parametrize("kwargs, lo, hi", [
    ({}, -10, 10),                        # straight: everything
    ({"clip": 2075.0}, -10, 7),           # saturation stops the range before the rail
    # cubic 0.01 x^3: step 6 misses the line through -5..5 by 2.16 - 6 * 0.178 = 1.1 lsb, past
    # the 0.5 lsb allowance plus 3 sigma; step 5 misses the line through -4..4 by only 0.66 lsb
    # (noise-free: that margin is too thin for a noisy table)
    ({"cubic": 0.01, "noise_lsb": 0.0}, -5, 5),
])
def test_robust_range_ends(kwargs, lo, hi):
    y, sigma, saturated = sweep(**kwargs)
    result = robust_linear_range(X, y, sigma, saturated, np.ones(X.size, dtype=bool))
    used = X[result.in_range]
    assert (used.min(), used.max()) == (lo, hi)
    assert all(result.excluded[i] == SATURATED for i in np.flatnonzero(saturated))


def test_a_lone_outlier_step_is_excluded_but_the_range_goes_on():
    y, sigma, saturated = sweep(outlier=15)
    result = robust_linear_range(X, y, sigma, saturated, np.ones(X.size, dtype=bool))
    assert not result.in_range[15] and result.excluded[15].startswith("off the line")
    assert result.in_range[[0, 14, 16, 20]].all()


def test_two_zero_dwells_and_a_one_sided_sweep():
    x = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 0.0])
    y = 100 + 5 * x
    result = robust_linear_range(x, y, np.full(6, 0.1), np.zeros(6, bool), np.ones(6, bool))
    assert result.in_range.all()


# A loose threshold lets the half-clipped step 8 in (local slope 5 vs 10): the rule's fragility.
@pytest.mark.parametrize("threshold, hi", [(0.05, 7), (0.6, 8)])
def test_slope_rule_stops_where_the_local_slope_departs(threshold, hi):
    y, _, _ = sweep(clip=2075.0)
    result = slope_threshold_range(X, y, np.ones(X.size, dtype=bool), threshold)
    used = X[result.in_range]
    assert used.max() == hi and used.min() == -10
    assert all(reason == OUTSIDE for reason in result.excluded.values())
