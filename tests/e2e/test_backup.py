"""Backup while a station streams, restore into a fresh data dir: real processes.

`wimucal serve` on embedded SQLite, a simulated station and its agent. Run 1 completes (its
calibrations are stored); run 2 is streaming when `wimucal backup` runs. Everything the
server had stored before the backup began (the server acks a step only after its commit, so
this holds every step and calibration acked by then) is read through the API first; the
backup is restored with `wimucal restore` into a new data dir and served by a second
`wimucal serve`, which returns all of it, byte for byte in the samples. Meanwhile the live
server kept ingesting: run 2 completes there with every step.
"""
from __future__ import annotations

import subprocess

from tests.e2e.conftest import (
    PROJECT_ROOT,
    START_TIMEOUT_S,
    AgentProcess,
    ServerProcess,
    SimulatorProcess,
    _wimucal,
    api_client,
    create_station,
    wait_until,
)
from tests.e2e.test_end_to_end import QUICK_STEPS, RUN_TIMEOUT_S, _finished

STATION = "lab-backup"
# Slow enough that run 2 is still streaming when the backup (a fresh process) is done: at x3
# with the backup after 2 steps, run 2 (~3.8 s of wall time left) once finished first, in a
# loaded run with three test processes on two cores; at x2 after 1 step, ~6.6 s are left.
TIME_SCALE = 2.0
STEPS_BEFORE_BACKUP = 1


def _start(api, serial: str) -> int:
    created = api.post("/api/v1/runs", json={"station": STATION, "device_serial": serial,
                                             "profile": "quick", "orientation": "+z"})
    assert created.status_code == 201, created.text
    return created.json()["id"]


def _stored(api, run_ids: list[int]) -> dict:
    """What the server holds of these runs: steps with their raw samples, calibrations."""
    held = {}
    for run_id in run_ids:
        steps = api.get(f"/api/v1/runs/{run_id}/steps").json()
        held[run_id] = {
            "steps": steps,
            "samples": {s["index"]: api.get(f"/api/v1/runs/{run_id}/steps/{s['index']}/samples",
                                            params={"format": "csv"}).text for s in steps},
            "calibrations": api.get(f"/api/v1/runs/{run_id}/calibrations").json(),
        }
    return held


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=PROJECT_ROOT, capture_output=True, text=True,
                          timeout=START_TIMEOUT_S)


def test_a_backup_taken_while_a_run_streams_restores_everything_acked_before_it(tmp_path):
    server = ServerProcess(f"sqlite:///{tmp_path / 'server' / 'wimucal.db'}",
                           tmp_path / "server").start()
    token = create_station(server.database_url, STATION)
    simulator = SimulatorProcess(tmp_path, seed=8, time_scale=TIME_SCALE)
    agent = AgentProcess(server.url, token, simulator.ports, tmp_path / "agent", STATION)
    restored = None
    try:
        with api_client(server, "operator") as api:
            wait_until(lambda: any(s["name"] == STATION and s["online"]
                                   for s in api.get("/api/v1/stations").json()),
                       START_TIMEOUT_S, f"station online ({agent.log})")
            serial = simulator.truth()["serial"]
            first = _start(api, serial)
            run = wait_until(lambda: _finished(api, first), RUN_TIMEOUT_S, "run 1 to finish")
            assert run["status"] == "completed" and run["calibrations"], run

            second = _start(api, serial)
            wait_until(lambda: len(api.get(f"/api/v1/runs/{second}/steps").json())
                       >= STEPS_BEFORE_BACKUP, RUN_TIMEOUT_S, "run 2's first steps")
            acked = _stored(api, [first, second])
            made = _run(_wimucal("backup", str(tmp_path / "backup"),
                                 "--data-dir", str(server.data_dir)))
            assert made.returncode == 0, made.stderr
            during = api.get(f"/api/v1/runs/{second}").json()
            assert during["status"] == "running", "the backup did not overlap the run"

            run = wait_until(lambda: _finished(api, second), RUN_TIMEOUT_S, "run 2 to finish")
            assert run["status"] == "completed", run
            assert [s["index"] for s in run["steps"]] == list(range(QUICK_STEPS))
        assert len(acked[second]["steps"]) < QUICK_STEPS  # the backup came mid-run

        put_back = _run(_wimucal("restore", str(tmp_path / "backup"),
                                 "--data-dir", str(tmp_path / "restored")))
        assert put_back.returncode == 0, put_back.stderr
        restored = ServerProcess(f"sqlite:///{tmp_path / 'restored' / 'wimucal.db'}",
                                 tmp_path / "restored").start()
        with api_client(restored, "qa") as api:
            after = _stored(api, [first, second])
        for run_id in (first, second):
            have = {s["index"]: s for s in after[run_id]["steps"]}
            for step in acked[run_id]["steps"]:
                assert have.get(step["index"]) == step, (run_id, step["index"])
                assert after[run_id]["samples"][step["index"]] == \
                    acked[run_id]["samples"][step["index"]]
            ids = {c["id"]: c for c in after[run_id]["calibrations"]}
            for calibration in acked[run_id]["calibrations"]:
                assert ids.get(calibration["id"]) == calibration
        assert acked[first]["calibrations"]
    finally:
        if restored is not None:
            restored.kill()
        agent.stop()
        simulator.stop()
        server.kill()
