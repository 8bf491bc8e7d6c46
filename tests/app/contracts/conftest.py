"""A fitted unit record (one simulated unit through its plan) for the contract tests."""
from __future__ import annotations

import pytest

from tests.app.calibration.unit_montecarlo import (
    fit_unit_with_pairs,
    make_unit,
    records_for,
    simulate_plan,
)


@pytest.fixture(scope="session")
def unit_record():
    sim = simulate_plan(make_unit(3), 3)
    return fit_unit_with_pairs(sim.runs, records_for(sim.runs))[0]
