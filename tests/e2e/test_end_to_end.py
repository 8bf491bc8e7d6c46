"""End to end with real processes: `wimucal serve`, `wimucal simulate`, `wimucal agent`.

On both SQLite and PostgreSQL: a run started through the REST API completes; its steps and
calibrations are stored; the aligned gyro's calibration matches the simulator's truth within its
uncertainty; once QA approves it the export returns it, and a second pull with the returned
cursor returns nothing new; the capture's packet counts are on the run. And the link: the server
killed and restarted mid-run, and the run still completes with every step stored once.
"""
from __future__ import annotations

import numpy as np

from agent.sim.wimu import UnitTruth
from app.contracts.profiles import get_profile
from tests.e2e.conftest import api_client
from tests.processes import wait_until

RUN_TIMEOUT_S = 120.0
# The aligned output's sensitivity may differ from the truth by this many standard errors.
TRUTH_SIGMAS = 4.0
QUICK_STEPS = len(get_profile("quick").steps())


def _truth_sensitivity(truth: dict, channel: str) -> float:
    """The simulated unit's sensitivity as a calibration defines it: the slope of the straight
    line through its noiseless response at the quick profile's rates (the truth's cubic term
    tilts that line by ~0.03 % from the linear coefficient over +-300 deg/s)."""
    rates_dps = np.array([step.commanded_rate_dps for step in get_profile("quick").steps()])
    codes = UnitTruth.from_json(truth).expected_code(channel, rates_dps)
    return float(np.polyfit(rates_dps, codes, 1)[0])


def _start_run(api, serial: str) -> int:
    created = api.post("/api/v1/runs", json={"station": "lab-1", "device_serial": serial,
                                             "profile": "quick", "orientation": "+z"})
    assert created.status_code == 201, created.text
    return created.json()["id"]


def _finished(api, run_id: int) -> dict | None:
    run = api.get(f"/api/v1/runs/{run_id}").json()
    return run if run["status"] in ("completed", "aborted", "error") else None


def _aligned_gyro(run: dict) -> dict:
    channel = f"gyro_{run['header']['aligned_axis'].lstrip('+-')}_440"
    return next(c for c in run["calibrations"] if c["channel"] == channel)


def test_a_run_started_through_the_api_is_stored_calibrated_and_exported(server,
                                                                         station_stack):
    _, simulator, agent = station_stack("lab-1", seed=3)
    truth = simulator.truth()
    with api_client(server, "operator") as operator, api_client(server, "qa") as qa:
        run_id = _start_run(operator, truth["serial"])
        run = wait_until(lambda: _finished(operator, run_id), RUN_TIMEOUT_S,
                         f"run {run_id} to finish ({agent.log})")
        assert (run["status"], run["reason"]) == ("completed", None), run
        assert [s["index"] for s in run["steps"]] == list(range(QUICK_STEPS))
        # The capture's packet counts (run.json "packets") reach the run's record.
        assert run["packets_accepted"] > 0 and run["packets_rejected"] is not None, run
        calibration = _aligned_gyro(run)
        expected = _truth_sensitivity(truth, calibration["channel"])
        assert abs(calibration["sensitivity"] - expected) <= \
            TRUTH_SIGMAS * calibration["sensitivity_stderr"], (calibration, expected)

        reviewed = qa.post(f"/api/v1/calibrations/{calibration['id']}/reviews",
                           json={"state": "approved", "comment": "e2e"})
        assert reviewed.status_code == 201, reviewed.text
        page = qa.get("/api/v1/export/calibrations", params={"limit": 100}).json()
        assert [r["calibration_id"] for r in page["records"]] == [calibration["id"]]
        assert page["records"][0]["sensitivity"] == calibration["sensitivity"]
        again = qa.get("/api/v1/export/calibrations",
                       params={"since": page["next_cursor"], "limit": 100}).json()
        assert again["records"] == [] and again["next_cursor"] == page["next_cursor"]
    # Every message acknowledged, nothing left to resend. The server has stored run_finished
    # when the API reports the run finished; its ack reaches the agent's spool a moment later.
    wait_until(lambda: agent.spool_files() == [], 30, "the spool to empty")


def test_a_server_killed_mid_run_loses_and_duplicates_no_step(server, station_stack):
    _, _, agent = station_stack("lab-1", seed=4, time_scale=4.0)
    with api_client(server, "operator") as operator:
        run_id = _start_run(operator, "WIMU-RESTART")
        wait_until(lambda: len(operator.get(f"/api/v1/runs/{run_id}").json()["steps"]) >= 1,
                   RUN_TIMEOUT_S, "the first step stored")
    server.kill()
    # The capture goes on while the server is away; its steps wait in the agent's spool.
    wait_until(lambda: len(agent.spool_files()) >= 2, RUN_TIMEOUT_S, "steps spooled offline")
    server.start()
    with api_client(server, "operator") as operator:
        run = wait_until(lambda: _finished(operator, run_id), RUN_TIMEOUT_S,
                         f"run {run_id} to finish ({agent.log})")
        assert run["status"] == "completed", run
        indices = [s["index"] for s in run["steps"]]
        assert indices == list(range(QUICK_STEPS))
    wait_until(lambda: agent.spool_files() == [], 30, "the spool to empty")
