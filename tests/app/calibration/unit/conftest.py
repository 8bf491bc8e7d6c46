"""One simulated unit through the whole plan (in memory, every realistic effect on), fitted."""
from __future__ import annotations

import pytest

from tests.app.calibration.unit_montecarlo import (
    SimulatedPlan,
    fit_unit_with_pairs,
    make_unit,
    records_for,
    simulate_plan,
)

SEED = 3


@pytest.fixture(scope="session")
def plan_sim() -> SimulatedPlan:
    return simulate_plan(make_unit(SEED), SEED)


@pytest.fixture(scope="session")
def plan_records(plan_sim):
    return records_for(plan_sim.runs)


@pytest.fixture(scope="session")
def unit_fit(plan_sim, plan_records):
    return fit_unit_with_pairs(plan_sim.runs, plan_records)
