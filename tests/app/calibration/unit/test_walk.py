"""The walking-bias GLS: its stated uncertainties cover the truth, its walk is found."""
from __future__ import annotations

import numpy as np
import pytest

from app.calibration.unit.walk import walk_gls


def test_intervals_cover_the_truth_and_the_walk_is_recovered():
    rng = np.random.default_rng(7)
    z, walks = [], []
    for _ in range(300):
        n = 200
        t = np.cumsum(rng.uniform(2, 4, n))
        x = np.column_stack((rng.uniform(-500, 500, n), rng.choice([-1.0, 1.0], n)))
        u = np.cumsum(np.r_[0, rng.normal(0, 0.05 * np.sqrt(np.diff(t)))])
        beta = np.array([3.7, 0.4])
        y = x @ beta + u + rng.normal(0, 0.05, n)
        fit = walk_gls(t, y, np.full(n, 0.05 ** 2), np.full(n, 2.0), x)
        stderr = np.sqrt(np.diag(fit.covariance))
        z.append(np.r_[fit.beta - beta, fit.level - u[-1]] / stderr)
        walks.append(fit.q_lsb_per_rts)
    coverage = np.mean(np.abs(np.array(z)) <= 1.96, axis=0)
    assert np.all((coverage >= 0.92) & (coverage <= 0.98)), coverage
    assert np.median(walks) == pytest.approx(0.05, rel=0.1)


def test_too_few_steps_and_disorder_are_refused():
    with pytest.raises(ValueError, match="expected at least 4"):
        walk_gls(np.arange(3.0), np.zeros(3), np.ones(3), np.ones(3), np.ones((3, 2)))
    with pytest.raises(ValueError, match="time order"):
        walk_gls(np.array([0, 2, 1, 3.0]), np.zeros(4), np.ones(4), np.ones(4),
                 np.zeros((4, 0)))
