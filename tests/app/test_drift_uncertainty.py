"""Issue 12 through the server: a poor fit's flag on the run page and in the export, and a
centripetal run's stored and exported uncertainty with its radius term (GUM budget)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.calibration.budget import STATION_DEFAULTS
from app.contracts.profiles import get_profile
from app.contracts.units import STANDARD_GRAVITY_M_S2
from app.models import Calibration
from app.services import profiles, runs
from tests.fixtures.run_data import SENSITIVITY_LSB_PER_DPS, ZERO_RATE_LSB, quick_header

RADIUS_M = 0.1
ACC_LSB_PER_G = 256.0


def _store(session_factory, station_name, serial, profile, radius_m, header, steps) -> int:
    with session_factory() as session:
        profiles.sync_profiles(session)
        run = runs.create_run(session, station_name=station_name, device_serial=serial,
                              profile_name=profile, orientation="+z", radius_m=radius_m,
                              operator="tester", kind="calibration")
        runs.mark_started(session, run.id, header)
        for step in steps:
            runs.store_step(session, run.id, **step)
        runs.finish_run(session, run.id, "completed", None)
        session.commit()
        return run.id


# A quick run with zero dwells long enough to show the bias standing still (4 s at each end
# and a return to zero): (rate [deg/s], dwell [s]).
POOR_FIT_PLAN = ((0.0, 4.0), (-300.0, 1.0), (-150.0, 1.0), (0.0, 2.0), (150.0, 1.0),
                 (300.0, 1.0), (0.0, 4.0))


@pytest.fixture
def poor_fit_run(session_factory, station_name):
    header = quick_header("WIMU-POOR")
    names = [c["name"] for c in header["channels"]]
    rng = np.random.default_rng(5)
    steps, t0_s = [], 0.0
    for index, (rate_dps, dwell_s) in enumerate(POOR_FIT_PLAN):
        n = int(dwell_s * 200)
        codes = np.full((n, len(names)), 512.0)
        # The -150 deg/s step reads 1 lsb high on the aligned output: 7 of its standard errors,
        # inside the range rule's allowance (so not excluded as an outlier); no line fits it,
        # and the zero dwells say the bias did not walk there.
        codes[:, names.index("gyro_z_440")] = (ZERO_RATE_LSB + SENSITIVITY_LSB_PER_DPS * rate_dps
                                               + (1.0 if index == 2 else 0.0))
        codes += rng.normal(0.0, 2.0, codes.shape)
        steps.append({"index": index, "commanded_rate_dps": rate_dps,
                      "t_s": t0_s + np.arange(n) / 200.0, "table_rate_dps": np.full(n, rate_dps),
                      "codes": np.rint(codes).astype(np.int64)})
        t0_s += dwell_s + 1.0
    return _store(session_factory, station_name, "WIMU-POOR", "quick", None, header, steps)


def _calibration(session_factory, run_id, channel):
    with session_factory() as session:
        return session.query(Calibration).filter_by(run_id=run_id, channel=channel).one().record


def test_a_poor_fit_is_flagged_on_the_run_page_and_in_the_export(client_as, session_factory,
                                                                  poor_fit_run):
    record = _calibration(session_factory, poor_fit_run, "gyro_z_440")
    assert record.flags and "poor fit" in record.flags[0]
    assert record.drift.birge_ratio > 2
    qa = client_as("qa")
    page = qa.get(f"/runs/{poor_fit_run}")
    assert 'data-testid="fit-flag"' in page.text and "poor fit: chi2/dof" in page.text
    target = next(c for c in qa.get(f"/api/v1/runs/{poor_fit_run}/calibrations").json()
                  if c["channel"] == "gyro_z_440")
    qa.post(f"/api/v1/calibrations/{target['id']}/reviews",
            json={"state": "approved"}).raise_for_status()
    exported = qa.get("/api/v1/export/calibrations").json()["records"]
    assert exported[0]["fit_flags"].startswith("poor fit")


def test_a_good_fit_carries_no_flag(session_factory, completed_run):
    assert _calibration(session_factory, completed_run(), "gyro_z_440").flags == ()


@pytest.fixture
def centripetal_run(session_factory, station_name):
    header = quick_header("WIMU-ACC") | {"stimulus": "centripetal", "radius_m": RADIUS_M,
                                         "centripetal_sign": 1, "profile": "acctst",
                                         "aligned_axis": "x"}
    names = [c["name"] for c in header["channels"]]
    rng = np.random.default_rng(7)
    steps, t0_s = [], 0.0
    for index, planned in enumerate(get_profile("acctst").steps(RADIUS_M)):
        rate_dps = planned.commanded_rate_dps
        force_g = math.radians(rate_dps) ** 2 * RADIUS_M / STANDARD_GRAVITY_M_S2
        n = 200
        codes = np.zeros((n, len(names)))
        codes[:, names.index("acc_x")] = 3.0 + ACC_LSB_PER_G * min(force_g, 1.9)
        codes[:, names.index("acc_z")] = ACC_LSB_PER_G
        codes[:, names.index("temp")] = 819.2 + 16.384 * 24.0
        codes += rng.normal(0.0, 1.5, codes.shape)
        steps.append({"index": index, "commanded_rate_dps": rate_dps,
                      "t_s": t0_s + np.arange(n) / 200.0,
                      "table_rate_dps": np.full(n, rate_dps), "codes": np.rint(codes)
                      .astype(np.int64)})
        t0_s += 2.0
    return _store(session_factory, station_name, "WIMU-ACC", "acctst", RADIUS_M, header, steps)


def test_a_centripetal_run_stores_and_exports_the_radius_term(client_as, session_factory,
                                                              centripetal_run):
    record = _calibration(session_factory, centripetal_run, "acc_x")
    budget = record.budget("sensitivity")
    radius = next(c for c in budget.components if c.source == "centripetal radius")
    expected = abs(record.sensitivity) * STATION_DEFAULTS["radius_tolerance_m"] / RADIUS_M
    assert radius.standard_uncertainty == pytest.approx(expected)
    assert radius.standard_uncertainty > 10 * record.sensitivity_stderr  # it dominates
    assert budget.combined_standard >= radius.standard_uncertainty
    assert budget.expanded == pytest.approx(2 * budget.combined_standard)
    assert record.temperature.mean_degC == pytest.approx(24.0, abs=0.2)
    qa = client_as("qa")
    assert 'data-source="centripetal radius"' in qa.get(f"/runs/{centripetal_run}").text
    target = next(c for c in qa.get(f"/api/v1/runs/{centripetal_run}/calibrations").json()
                  if c["channel"] == "acc_x")
    qa.post(f"/api/v1/calibrations/{target['id']}/reviews",
            json={"state": "approved"}).raise_for_status()
    row = qa.get("/api/v1/export/calibrations").json()["records"][0]
    assert row["sensitivity_from_radius"] == pytest.approx(record.radius
                                                           .sensitivity_stderr_from_radius)
    assert row["sensitivity_expanded_k2"] == pytest.approx(budget.expanded)
    assert row["sensitivity_expanded_k2"] >= 2 * radius.standard_uncertainty
