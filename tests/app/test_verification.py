"""Verification runs compare their fresh fit with the calibration in force, by the criterion
the limits give (tolerance as seeded, or the combined expanded uncertainty), store the result,
show it, and never become the values in force."""
from __future__ import annotations

import math

import pytest

from app.models import Calibration, VerificationResult
from app.pages.limits_form import row_texts
from app.services import calibrations, limit_edits, verification
from app.services.limits import load_version
from tests.fixtures.run_data import SENSITIVITY_LSB_PER_DPS

SERIAL = "WIMU-V1"
# The seeded sensitivity tolerance of the 4.5X output (migration 0004): 1 % of the datasheet.
TOLERANCE = 0.037


@pytest.fixture
def calibrated(session_factory, completed_run):
    """A unit calibrated and approved; returns the approved gyro_z_440 calibration's id."""
    run_id = completed_run(SERIAL)
    with session_factory() as session:
        for c in calibrations.list_for_run(session, run_id):
            calibrations.review(session, c.id, "approved", "quinn", None)
        session.commit()
        return next(c.id for c in calibrations.list_for_run(session, run_id)
                    if c.channel == "gyro_z_440")


def _results(session, run_id: int) -> dict[tuple[str, str], VerificationResult]:
    return {(r.channel, r.quantity): r for r in verification.verdict(session, run_id).results}


@pytest.mark.parametrize("gain, outcome", [(1.003, "pass"), (1.02, "fail")])
def test_a_drift_beyond_the_tolerance_fails_and_one_within_passes(
        session_factory, calibrated, completed_run, gain, outcome):
    run_id = completed_run(SERIAL, kind="verification", seed=1, gain=gain)
    with session_factory() as session:
        result = _results(session, run_id)[("gyro_z_440", "sensitivity")]
        assert (result.criterion, result.allowed) == ("tolerance", TOLERANCE)
        assert result.reference_calibration_id == calibrated
        assert math.isclose(result.difference, (gain - 1) * SENSITIVITY_LSB_PER_DPS,
                            rel_tol=0.05)
        assert result.outcome == outcome
        assert verification.verdict(session, run_id).outcome == outcome
        # Never the values in force: the calibration run's stays current.
        _, current = calibrations.current_for_device(session, SERIAL)
        assert calibrated in {c.id for c in current}


def test_the_uncertainty_criterion_uses_the_combined_expanded_uncertainty(
        session_factory, calibrated, completed_run):
    with session_factory() as session:
        rows = [row_texts(lim) for lim in load_version(session, 1).limits]
        for row in rows:
            row["verify_by"] = "uncertainty"
            row["verify_tolerance"] = ""
        limit_edits.save_version(session, rows, "verify by uncertainty", "quinn")
        session.commit()
    run_id = completed_run(SERIAL, kind="verification", seed=2, gain=1.0)
    with session_factory() as session:
        result = _results(session, run_id)[("gyro_z_440", "sensitivity")]
        fresh = session.get(Calibration, result.calibration_id)
        reference = session.get(Calibration, calibrated)
        # Each side's GUM budget, expanded (k = 2): app/services/uncertainty.py
        expected = math.hypot(fresh.record.budget("sensitivity").expanded,
                              reference.record.budget("sensitivity").expanded)
        assert result.criterion == "uncertainty" and fresh.limits_version == 2
        assert math.isclose(result.allowed, expected, rel_tol=1e-12)
        assert result.outcome == ("pass" if abs(result.difference) <= expected else "fail")


def test_nothing_in_force_is_no_verdict_not_a_pass(session_factory, completed_run):
    run_id = completed_run("WIMU-NEW", kind="verification")
    with session_factory() as session:
        verdict = verification.verdict(session, run_id)
        assert verdict.outcome == "none" and verdict.results
        assert {r.outcome for r in verdict.results} == {"none"}
        assert {r.reference_calibration_id for r in verdict.results} == {None}


def test_a_reanalysis_verifies_again_and_the_verdict_follows_the_newest_version(
        session_factory, calibrated, completed_run):
    run_id = completed_run(SERIAL, kind="verification", seed=3, gain=1.02)
    with session_factory() as session:
        calibrations.reanalyse(session, run_id, "slope", None, "quinn")
        session.commit()
        verdict = verification.verdict(session, run_id)
        versions = {session.get(Calibration, r.calibration_id).version for r in verdict.results}
        assert versions == {2} and verdict.outcome == "fail"


def test_the_device_and_run_pages_show_the_verdict(client_as, calibrated, completed_run):
    run_id = completed_run(SERIAL, kind="verification", seed=1, gain=1.02)
    client = client_as("operator")
    run_page = client.get(f"/runs/{run_id}").text
    assert 'data-testid="verification" data-outcome="fail"' in run_page
    assert "not verified" in run_page
    device_page = client.get(f"/devices/{SERIAL}").text
    assert 'data-testid="verification" data-outcome="fail"' in device_page
