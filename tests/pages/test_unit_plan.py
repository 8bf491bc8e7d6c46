"""A unit's whole calibration plan end to end: real `wimucal serve`, `simulate` and `agent`
processes over ptys, REST to start each run, the browser for QA.

The operator re-mounts the simulated unit between runs (the simulator's control socket: the
mount is physical), starts each of the plan's runs through the REST API, and the last one
completes the plan: the server fits one unit calibration. QA opens the device page in
Chromium, sees the plan complete in the completeness matrix, approves the unit as a whole;
then the unit calibration is in force, the export carries it with every channel, and both
imucal files load with imucal's own loader and calibrate as apply_unit does.
"""
from __future__ import annotations

import json
from contextlib import closing

import numpy as np
import pytest
from imucal.management import load_calibration_info
from playwright.sync_api import Page, expect

from agent.sim.station import send_control
from app.calibration.unit import apply_unit
from app.contracts.channels import CHANNEL_NAMES
from app.contracts.plan import PLANS
from app.contracts.unit_calibration import UnitCalibration
from app.contracts.units import STANDARD_GRAVITY_M_S2
from tests.pages.conftest import (
    QA,
    STATION,
    log_in,
    running_station,
    screenshot,
    wait_until,
)

TIME_SCALE = 12.0
RUN_TIMEOUT_S = 240.0
# The plan is 18 runs, 900 s of table time (75 s at TIME_SCALE) plus each run's start, capture
# and analysis: on a loaded 2-core box that is minutes, beyond the suite's default 300 s.
PLAN_TIMEOUT_S = 1200
PLAN = PLANS["tyndall-imu-v3"]


@pytest.fixture
def plan_station(server, tmp_path):
    truth_path = tmp_path / "truth.json"
    with running_station(server, tmp_path, seed=8, time_scale=TIME_SCALE,
                         simulate_args=("--truth-out", str(truth_path))) as ports:
        yield ports, json.loads(truth_path.read_text()), tmp_path


def _run_plan(api, ports, serial: str, log) -> list[int]:
    run_ids = []
    for profile, orientation, radius_m, _keys in PLAN.runs():
        reply = send_control(ports["control"], f"mount {orientation} radius={radius_m or 0}")
        assert reply["ok"], reply
        created = api.post("/api/v1/runs", json={
            "station": STATION, "device_serial": serial, "profile": profile,
            "orientation": orientation, "radius_m": radius_m})
        assert created.status_code == 201, created.text
        run_id = created.json()["id"]

        def finished(run_id=run_id):
            run = api.get(f"/api/v1/runs/{run_id}").json()
            return run if run["status"] in ("completed", "aborted", "error") else None
        run = wait_until(finished, RUN_TIMEOUT_S, f"run {run_id} ({profile} {orientation}) "
                         f"to finish ({log})")
        assert (run["status"], run["reason"]) == ("completed", None), run
        run_ids.append(run_id)
    return run_ids


@pytest.mark.timeout(PLAN_TIMEOUT_S)
def test_the_whole_plan_makes_one_unit_calibration_qa_approves_it(page: Page, server,
                                                                  plan_station):
    ports, truth, work_dir = plan_station
    serial = truth["serial"]
    with closing(server.api()) as api:
        run_ids = _run_plan(api, ports, serial, work_dir / "agent.log")
        [unit] = api.get(f"/api/v1/devices/{serial}/unit-calibrations").json()
        assert unit["run_ids"] == run_ids and unit["qa_state"] == "pending"

    log_in(page, server, QA, f"/devices/{serial}")
    expect(page.get_by_test_id("plan-complete")).to_be_visible()
    expect(page.locator("#completeness td[data-state=missing]")).to_have_count(0)
    expect(page.locator("#completeness td[data-state=captured]").first).to_be_visible()
    screenshot(page, "unit-plan-01-complete")
    form = page.get_by_test_id(f"unit-review-{unit['id']}")
    form.locator("input[name=comment]").fill("whole plan, no flags")
    form.get_by_role("button", name="Approve unit").click()
    page.wait_for_url(f"**/devices/{serial}#unit-calibration-{unit['id']}")
    expect(page.locator(f"#unit-calibration-{unit['id']} .qa-cell")).to_contain_text("approved")
    expect(page.locator("#completeness td[data-state=captured]")).to_have_count(0)
    expect(page.locator("#completeness td[data-state=approved]").first).to_be_visible()
    screenshot(page, "unit-plan-02-approved")

    with closing(server.api()) as api:
        current = api.get(f"/api/v1/devices/{serial}/calibration")
        assert current.status_code == 200, current.text
        record = UnitCalibration.from_dict(current.json()["unit_calibration"]["record"])
        carried = {c for t in (*record.gyro, record.accelerometer) for c in t.channels} | set(
            record.magnetometer.channels) | {record.temperature.channel}
        assert carried == set(CHANNEL_NAMES)
        exported = api.get("/api/v1/export/unit-calibrations").json()["records"]
        assert [(r["unit_calibration_id"], r["event"]) for r in exported] == \
            [(unit["id"], "approved")]
        assert UnitCalibration.from_dict(exported[0]["calibration"]) == record
        for gyro_range in ("440", "2000"):
            text = api.get(f"/api/v1/unit-calibrations/{unit['id']}/imucal",
                           params={"gyro_range": gyro_range}).text
            path = work_dir / f"imucal-{gyro_range}.json"
            path.write_text(text)
            info = load_calibration_info(path)
            assert f"gyro_x_{gyro_range}" in info.comment
            _assert_imucal_applies_the_record(info, record, gyro_range)


def _assert_imucal_applies_the_record(info, record: UnitCalibration, gyro_range: str) -> None:
    """imucal's calibrate() of the downloaded file gives apply_unit's values for the
    accelerometer and the gyro range: the file carries those six channels' model."""
    rng = np.random.default_rng(11)
    codes = np.zeros((50, len(CHANNEL_NAMES)))
    acc_cols = [CHANNEL_NAMES.index(n) for n in record.accelerometer.channels]
    gyr_cols = [CHANNEL_NAMES.index(n) for n in record.triad(f"gyro_{gyro_range}").channels]
    codes[:, acc_cols] = rng.integers(-300, 300, (50, 3))
    codes[:, gyr_cols] = rng.integers(1000, 3000, (50, 3))
    ours = apply_unit(record, codes)
    acc, gyr = info.calibrate(codes[:, acc_cols], codes[:, gyr_cols], "lsb", "lsb")
    assert np.max(np.abs(acc / STANDARD_GRAVITY_M_S2 - ours[:, acc_cols])) < 1e-9
    assert np.max(np.abs(gyr - ours[:, gyr_cols])) < 1e-9
