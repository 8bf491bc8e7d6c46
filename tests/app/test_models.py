"""Services on a migrated database (SQLite and PostgreSQL): stations, runs, steps, versions."""
from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import func, select, text

from app.models import Calibration, Device, StepSamples
from app.services import (
    Conflict,
    Invalid,
    NotFound,
    calibrations,
    devices,
    profiles,
    runs,
    stations,
)
from tests.fixtures.run_data import SENSITIVITY_LSB_PER_DPS, ZERO_RATE_LSB, quick_header, quick_step


def test_station_token_authenticates_until_revoked(session):
    station, token = stations.create_station(session, "lab-a")
    assert token not in station.token_sha256 and len(token) >= 40
    assert stations.authenticate(session, token).name == "lab-a"
    assert stations.authenticate(session, token + "x") is None
    stations.revoke_station(session, "lab-a")
    assert stations.authenticate(session, token) is None
    with pytest.raises(Conflict):
        stations.create_station(session, "lab-a")


@pytest.mark.parametrize("serial, expected", [
    ("wimu-07", "WIMU-07"), ("  Wimu-07 ", "WIMU-07"), ("A.b_C-9", "A.B_C-9")])
def test_serials_are_case_insensitive(session, serial, expected):
    assert devices.get_or_create_device(session, serial).serial == expected
    assert devices.get_or_create_device(session, expected.lower()).serial == expected
    assert session.scalar(select(func.count(Device.id))) == 1


@pytest.mark.parametrize("serial", ["", "x" * 33, "has space", "slash/no", "ü"])
def test_bad_serial_says_what_is_expected(session, serial):
    with pytest.raises(Invalid, match="1-32 characters"):
        devices.normalise_serial(serial)


def _new_run(session, station, **overrides):
    profiles.sync_profiles(session)
    args = dict(station_name=station, device_serial="wimu-1", profile_name="quick",
                orientation="+z", radius_m=None, operator="op")
    return runs.create_run(session, **{**args, **overrides})


@pytest.mark.parametrize("overrides, error, message", [
    ({"station_name": "nope"}, NotFound, "no station"),
    ({"profile_name": "nope"}, NotFound, "expected one of"),
    ({"orientation": "up"}, Invalid, "orientation"),
    ({"profile_name": "acctst"}, Invalid, "radius_m"),
    ({"radius_m": -1.0}, Invalid, "positive"),
    ({"kind": "test"}, Invalid, "calibration, verification, rerun"),
])
def test_create_run_validates(session, station_name, overrides, error, message):
    with pytest.raises(error, match=message):
        _new_run(session, station_name, **overrides)


def test_centripetal_run_snapshots_steps_for_its_radius(session, station_name):
    run = _new_run(session, station_name, profile_name="acctst", radius_m=0.2)
    nominal = profiles.get_profile(session, "acctst").steps
    assert run.profile_snapshot["steps"] != nominal  # the table depends on the radius
    assert run.status == "queued" and run.radius_m == 0.2


def test_store_step_is_idempotent_and_refuses_a_different_payload(session, station_name):
    run = _new_run(session, station_name)
    runs.mark_started(session, run.id, quick_header("WIMU-1"))
    assert runs.store_step(session, run.id, **quick_step(0)) is not None
    assert runs.store_step(session, run.id, **quick_step(0)) is None
    with pytest.raises(Conflict, match="different payload"):
        runs.store_step(session, run.id, **quick_step(0, seed=1))
    with pytest.raises(Conflict, match="different payload"):  # the same samples, other extra
        runs.store_step(session, run.id, **quick_step(0), extra={"file": "other.csv"})
    session.commit()
    _, samples, names = runs.step_samples(session, run.id, 0)
    np.testing.assert_array_equal(samples.codes, quick_step(0)["codes"])
    assert names[3] == "gyro_x_440"


@pytest.mark.parametrize("change, message", [
    ({"codes": np.zeros((200, 5))}, "5 columns"),
    ({"t_s": np.zeros(3)}, "one entry per sample"),
    ({"codes": np.full((200, 13), 0.5)}, "integer codes"),
    ({"index": -1}, "index"),
])
def test_store_step_rejects_malformed_samples(session, station_name, change, message):
    run = _new_run(session, station_name)
    runs.mark_started(session, run.id, quick_header("WIMU-1"))
    with pytest.raises(Invalid, match=message):
        runs.store_step(session, run.id, **{**quick_step(0), **change})


def test_raw_samples_are_a_separate_compressed_attachment(session, completed_run):
    run_id = completed_run()
    blob_bytes = session.scalar(select(func.sum(func.length(StepSamples.data))))
    raw_bytes = 6 * 200 * (13 * 4 + 16)
    assert 0 < blob_bytes < raw_bytes
    assert runs.get_run(session, run_id).steps[0].summary["channels"]["gyro_z_440"]


def test_finish_completed_stores_version_one_once(session, completed_run):
    run_id = completed_run()
    run = runs.get_run(session, run_id)
    assert run.status == "completed" and run.packets_accepted == 1200 and run.packets_rejected == 3
    first = {c.channel: c for c in run.calibrations}
    assert {c.version for c in first.values()} == {1}
    aligned = first["gyro_z_440"]
    assert aligned.role == "aligned"
    assert aligned.sensitivity == pytest.approx(SENSITIVITY_LSB_PER_DPS,
                                                abs=5 * aligned.sensitivity_stderr)
    assert aligned.zero_offset_lsb == pytest.approx(ZERO_RATE_LSB,
                                                    abs=5 * aligned.zero_offset_stderr)
    runs.finish_run(session, run_id, "completed", None)  # a resent run_finished
    assert session.scalar(select(func.count(Calibration.id))) == len(first)
    with pytest.raises(Conflict, match="already finished as completed"):
        runs.finish_run(session, run_id, "aborted", "late")


def test_reanalyse_adds_versions_and_review_appends_events(session, completed_run):
    run_id = completed_run()
    added = calibrations.reanalyse(session, run_id, "robust", None, "qa")
    assert {c.version for c in added} == {2} and {c.created_by for c in added} == {"qa"}
    slope = calibrations.reanalyse(session, run_id, "slope", None, "qa")
    assert {(c.version, c.method) for c in slope} == {(3, "slope")}
    target = next(c for c in added if c.channel == "gyro_z_440")
    calibrations.review(session, target.id, "approved", "qa", "ok")
    calibrations.review(session, target.id, "rejected", "qa", "second look")
    session.commit()
    reviews = calibrations.get_calibration(session, target.id).reviews
    assert [r.state for r in reviews] == ["approved", "rejected"]
    with pytest.raises(Conflict, match="already rejected"):
        calibrations.review(session, target.id, "rejected", "qa", None)


def test_current_for_device_takes_newest_approved_aligned(session, completed_run):
    older, newer = completed_run(seed=1), completed_run(seed=2)
    verification = completed_run(kind="verification", seed=3)
    with pytest.raises(NotFound, match="no approved calibration"):
        calibrations.current_for_device(session, "wimu-0001")
    for run_id in (older, newer, verification):
        for c in runs.get_run(session, run_id).calibrations:
            calibrations.review(session, c.id, "approved", "qa", None)
    session.commit()
    device, current = calibrations.current_for_device(session, "wimu-0001")
    assert {c.run_id for c in current} == {newer}
    assert {c.channel for c in current} == {"gyro_z_440", "gyro_z_2000"}


def test_sqlite_has_wal_and_foreign_keys(tmp_path):
    from app.db import make_engine
    engine = make_engine(f"sqlite:///{tmp_path / 'pragmas.db'}")
    with engine.connect() as connection:
        assert connection.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert connection.execute(text("PRAGMA foreign_keys")).scalar() == 1
    engine.dispose()


def test_provisioned_station_token_from_settings(settings, database_url):
    from app.main import create_app
    token = "t" * 40
    app = create_app(settings.model_copy(update={"station_tokens": {"sim-station": token}}))
    with app.state.session_factory() as session:
        assert stations.authenticate(session, token).name == "sim-station"
        with pytest.raises(Invalid, match="at least 32"):
            stations.provision(session, "x", "short")
    app.state.engine.dispose()


def test_a_run_with_steps_missing_ends_incomplete_and_uncalibrated(session, station_name):
    run = _new_run(session, station_name)
    header = {**quick_header("WIMU-1"), "steps_total": 6}
    runs.mark_started(session, run.id, header)
    for index in (0, 1, 2, 4):  # step 3 was refused or lost; 5 never came
        runs.store_step(session, run.id, **quick_step(index))
    finished = runs.finish_run(session, run.id, "completed", None)
    assert finished.status == "incomplete"
    assert finished.reason == ("incomplete: 4 of 6 planned steps stored (missing 3, 5); "
                               "not calibrated: run the profile again")
    assert finished.calibrations == []
    runs.finish_run(session, run.id, "completed", None)  # the station's resend changes nothing
    assert runs.get_run(session, run.id).status == "incomplete"
