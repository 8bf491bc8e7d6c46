"""Unit calibrations through the services and the REST API, on both databases.

One simulated unit's whole plan (tests/app/calibration/unit_montecarlo.py, every effect on)
is stored run by run as the agent's messages would store it; the last run completes the plan
and the server fits the unit.
"""
from __future__ import annotations

import json
import re
from datetime import timedelta

import numpy as np
import pytest
from imucal.management import load_calibration_info

from app.contracts.plan import PLANS
from app.contracts.unit_calibration import UnitCalibration
from app.models import UnitCalibration as UnitRow
from app.services import profiles, runs
from tests.app.calibration.unit_montecarlo import make_unit, simulate_plan

SERIAL = "SIM-UNIT-1"


@pytest.fixture(scope="module")
def plan_runs():
    return simulate_plan(make_unit(5), 5).runs


def _store(session_factory, station_name, run_data, serial=SERIAL):
    header = run_data.header
    with session_factory() as session:
        profiles.sync_profiles(session)
        run = runs.create_run(session, station_name=station_name, device_serial=serial,
                              profile_name=header["profile"], orientation=header["orientation"],
                              radius_m=header["radius_m"], operator="tester", kind="calibration")
        runs.mark_started(session, run.id, {
            **header, "device_serial": serial, "steps": [],
            "channels": [{"name": c.name, "kind": c.kind, "unit": c.unit}
                         for c in run_data.channels]})
        for step in run_data.steps:
            runs.store_step(session, run.id, index=step.index,
                            commanded_rate_dps=step.commanded_rate_dps, t_s=step.t_s,
                            table_rate_dps=step.table_rate_dps, codes=step.codes)
        runs.finish_run(session, run.id, "completed", None)
        session.commit()
        return run.id


@pytest.fixture
def stored_plan(session_factory, station_name, plan_runs):
    def store(skip: int | None = None) -> list[int]:
        return [_store(session_factory, station_name, r) for i, r in enumerate(plan_runs)
                if i != skip]
    return store


def test_an_incomplete_plan_lists_what_is_missing(client_as, stored_plan, plan_runs):
    skip = next(i for i, r in enumerate(plan_runs)
                if r.header["profile"] == "unitrate" and r.header["orientation"][:2] == "+y")
    stored_plan(skip=skip)
    qa = client_as("qa", "qa-kim")
    completeness = qa.get(f"/api/v1/devices/{SERIAL}/completeness").json()
    assert completeness["complete"] is False
    assert completeness["missing"] == ["+y up on the 440 range", "+y up on the 2000 range"]
    assert completeness["next"]["profiles"][0] == "unitrate"
    assert completeness["next"]["orientation"] == "+y,+x"
    assert qa.get(f"/api/v1/devices/{SERIAL}/unit-calibrations").json() == []
    response = qa.post(f"/api/v1/devices/{SERIAL}/unit-calibrations")
    assert response.status_code == 409
    assert response.json()["detail"] == (f"device {SERIAL}: incomplete: needs +y up on the "
                                         "440 range; +y up on the 2000 range")
    calibration = qa.get(f"/api/v1/devices/{SERIAL}/calibration")
    assert calibration.status_code == 404
    assert "incomplete: needs +y up on the 440 range" in calibration.json()["detail"]


def test_the_whole_plan_makes_one_unit_calibration_that_qa_approves(client_as, stored_plan,
                                                                    session_factory, tmp_path):
    run_ids = stored_plan()
    qa = client_as("qa", "qa-kim")
    [listed] = qa.get(f"/api/v1/devices/{SERIAL}/unit-calibrations").json()
    assert listed["run_ids"] == run_ids and listed["qa_state"] == "pending"
    assert listed["created_by"] == "server" and listed["flag_count"] == 0
    pending = qa.get(f"/api/v1/devices/{SERIAL}/calibration")
    assert pending.status_code == 404 and "a QA reviewer must approve" in pending.json()["detail"]
    review = qa.post(f"/api/v1/unit-calibrations/{listed['id']}/reviews",
                     json={"state": "approved", "comment": "plan complete"})
    assert review.status_code == 201 and review.json()["reviewer"] == "qa-kim"
    body = qa.get(f"/api/v1/devices/{SERIAL.lower()}/calibration").json()
    record = UnitCalibration.from_dict(body["unit_calibration"]["record"])
    assert [r.run_id for r in record.runs] == [str(i) for i in run_ids]
    assert body["completeness"]["complete"] is True
    assert {i["state"] for i in body["completeness"]["items"]} == {"approved"}
    assert record.device_serial == SERIAL and record.device_model == "tyndall-imu-v3"
    before = body["approved_at"]
    earlier = qa.get(f"/api/v1/devices/{SERIAL}/calibration",
                     params={"at": "2020-01-01T00:00:00Z"})
    assert earlier.status_code == 404 and "on 2020-01-01" in earlier.json()["detail"]
    assert qa.get(f"/api/v1/devices/{SERIAL}/calibration", params={"at": "yesterday"}
                  ).status_code == 422
    # Rejected later: the approval stays in force for a date before the rejection.
    assert qa.post(f"/api/v1/unit-calibrations/{listed['id']}/reviews",
                   json={"state": "rejected"}).status_code == 201
    assert qa.get(f"/api/v1/devices/{SERIAL}/calibration").status_code == 404
    with session_factory() as session:
        row = session.get(UnitRow, listed["id"])
        approved_event = row.reviews[0].created_at
    then = (approved_event + timedelta(microseconds=1)).isoformat()
    in_force_then = qa.get(f"/api/v1/devices/{SERIAL}/calibration", params={"at": then})
    assert in_force_then.status_code == 200, in_force_then.text
    assert in_force_then.json()["approved_at"] == before
    for gyro_range in ("440", "2000"):
        imucal = qa.get(f"/api/v1/unit-calibrations/{listed['id']}/imucal",
                        params={"gyro_range": gyro_range})
        path = tmp_path / f"imucal-{gyro_range}.json"
        path.write_text(imucal.text)
        info = load_calibration_info(path)
        assert np.allclose(np.diag(info.K_g), record.triad(f"gyro_{gyro_range}")
                           .scale_lsb_per_unit)
    export = qa.get("/api/v1/export/unit-calibrations").json()
    assert [r["event"] for r in export["records"]] == ["approved", "rejected"]
    exported = UnitCalibration.from_dict(export["records"][0]["calibration"])
    assert {c for t in (*exported.gyro, exported.accelerometer) for c in t.channels} | set(
        exported.magnetometer.channels) | {exported.temperature.channel} == {
        "acc_x", "acc_y", "acc_z", "gyro_x_440", "gyro_y_440", "gyro_z_440", "gyro_x_2000",
        "gyro_y_2000", "gyro_z_2000", "mag_x", "mag_y", "mag_z", "temp"}
    assert json.loads(json.dumps(export))["next_cursor"]


def test_runs_of_another_unit_under_the_same_serial_are_refused(client_as, stored_plan,
                                                                session_factory, station_name,
                                                                plan_runs):
    stored_plan()
    other = simulate_plan(make_unit(6), 6).runs[1]      # a unitrate run of another unit
    run_id = _store(session_factory, station_name, other)
    qa = client_as("qa", "qa-kim")
    response = qa.post(f"/api/v1/devices/{SERIAL}/unit-calibrations")
    assert response.status_code == 422
    assert "runs of different units" in response.json()["detail"]
    assert "has unit id" in response.json()["detail"]
    assert f"run {run_id} has " in response.json()["detail"]
    assert len(qa.get(f"/api/v1/devices/{SERIAL}/unit-calibrations").json()) == 1


def test_the_device_page_shows_the_matrix_and_qa_approves_the_unit(client_as, stored_plan,
                                                                   plan_runs):
    stored_plan()
    qa = client_as("qa", "qa-kim")
    page = qa.get(f"/devices/{SERIAL}")
    assert page.status_code == 200
    html = page.text
    assert 'id="completeness"' in html and 'data-testid="plan-complete"' in html
    assert html.count('data-state="captured"') == sum(len(i.calibrates) for i in
                                                      PLANS["tyndall-imu-v3"].items)
    [listed] = qa.get(f"/api/v1/devices/{SERIAL}/unit-calibrations").json()
    response = qa.post(f"/unit-calibrations/{listed['id']}/review",
                       data={"state": "approved", "comment": "ok"}, follow_redirects=False)
    assert response.status_code == 303
    assert qa.get(f"/api/v1/devices/{SERIAL}/calibration").status_code == 200
    after = qa.get(f"/devices/{SERIAL}").text
    assert 'data-state="captured"' not in after and 'data-state="approved"' in after
    feedback = qa.get("/runs/new/serial", params={"device_serial": SERIAL}).text
    assert 'data-testid="plan-complete"' in feedback


def test_the_start_form_proposes_the_next_mounting(client_as, stored_plan, plan_runs):
    stored_plan(skip=0)                                 # the first static position, +z up
    operator = client_as("operator", "olly")
    feedback = operator.get("/runs/new/serial", params={"device_serial": SERIAL}).text
    # The later +z static run stands for the first; a second is still needed.
    assert "+z up at rest again" in feedback
    form = operator.get("/runs/new", params={"device_serial": SERIAL}).text
    assert re.search(r'<option value="static"[^>]*selected', form), form
    assert re.search(r'name="orientation"[^>]*value="\+z,\+x"', form) or \
        re.search(r'value="\+z,\+x"[^>]*selected', form), form
