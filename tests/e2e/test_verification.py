"""Verification that verifies, with real processes (`wimucal serve`, `simulate`, `agent`) and
the simulator's realistic effects on (bias walk, temperature, misalignment, g-sensitivity):
a simulated unit is calibrated and approved; then the same unit (its truth file) is simulated
again with the aligned gyro outputs' sensitivity drifted within the seeded tolerance (1 % of
the datasheet) and beyond it. The first verification passes, the second fails, and neither
replaces the values in force."""
from __future__ import annotations

import json
from pathlib import Path

from tests.e2e.conftest import (
    START_TIMEOUT_S,
    AgentProcess,
    SimulatorProcess,
    api_client,
    create_station,
)
from tests.processes import wait_until

RUN_TIMEOUT_S = 120.0
STATION = "lab-v"
ALIGNED = ("gyro_z_440", "gyro_z_2000")  # mounted +z on the table axis


def _drifted(truth_path: Path, factor: float, out: Path) -> Path:
    truth = json.loads(truth_path.read_text())
    for name in ALIGNED:
        truth["channels"][name]["sensitivity_lsb_per_unit"] *= factor
    out.write_text(json.dumps(truth))
    return out


def _run(server, token: str, work: Path, *, kind: str, serial: str, seed: int = 21,
         unit: Path | None = None) -> tuple[dict, Path]:
    """One quick run of `kind` on a fresh simulator + agent; the finished run and the truth."""
    work.mkdir(parents=True)
    simulator = SimulatorProcess(work, seed=seed, time_scale=8.0, unit=unit,
                                 extra_args=("--orientation", "+z"))
    agent = AgentProcess(server.url, token, simulator.ports, work / "agent", STATION)
    try:
        with api_client(server, "operator") as operator:
            wait_until(lambda: any(s["name"] == STATION and s["online"]
                                   for s in operator.get("/api/v1/stations").json()),
                       START_TIMEOUT_S, f"station online ({agent.log})")
            created = operator.post("/api/v1/runs", json={
                "station": STATION, "device_serial": serial, "profile": "quick",
                "orientation": "+z", "kind": kind})
            assert created.status_code == 201, created.text
            run_id = created.json()["id"]

            def finished():
                run = operator.get(f"/api/v1/runs/{run_id}").json()
                return run if run["status"] in ("completed", "aborted", "error") else None
            run = wait_until(finished, RUN_TIMEOUT_S, f"run {run_id} ({agent.log})")
            assert run["status"] == "completed", run
            return run, Path(simulator.ports["truth"])
    finally:
        agent.stop()
        simulator.stop()


def test_a_drift_beyond_the_tolerance_fails_verification_and_one_within_passes(server,
                                                                              tmp_path):
    token = create_station(server.database_url, STATION)
    calibration, truth = _run(server, token, tmp_path / "calibrate", kind="calibration",
                              serial="WIMU-DRIFT")
    serial = calibration["device_serial"]
    with api_client(server, "qa") as qa:
        approved = set()
        for c in calibration["calibrations"]:
            if c["channel"] in ALIGNED:
                assert qa.post(f"/api/v1/calibrations/{c['id']}/reviews",
                               json={"state": "approved"}).status_code == 201
                approved.add(c["id"])

    verdicts = {}
    for label, factor in (("within", 1.002), ("beyond", 1.03)):
        unit = _drifted(truth, factor, tmp_path / f"truth-{label}.json")
        run, _ = _run(server, token, tmp_path / label, kind="verification", serial=serial,
                      unit=unit)
        with api_client(server, "operator") as reader:
            verdicts[label] = reader.get(f"/api/v1/runs/{run['id']}/verification").json()
            current = reader.get(f"/api/v1/devices/{serial}/channel-values").json()
            assert {c["calibration_id"] for c in current["channels"]} == approved

    within = {(r["channel"], r["quantity"]): r for r in verdicts["within"]["results"]}
    beyond = {(r["channel"], r["quantity"]): r for r in verdicts["beyond"]["results"]}
    assert verdicts["within"]["outcome"] == "pass", verdicts["within"]
    assert verdicts["beyond"]["outcome"] == "fail", verdicts["beyond"]
    for name in ALIGNED:
        assert within[(name, "sensitivity")]["criterion"] == "tolerance"
        assert within[(name, "sensitivity")]["reference_calibration_id"] in approved
        assert beyond[(name, "sensitivity")]["outcome"] == "fail"
        # 3 % of the unit's own sensitivity, within what the fits can tell.
        reference = beyond[(name, "sensitivity")]["reference"]
        assert abs(beyond[(name, "sensitivity")]["difference"] - 0.03 * reference) < \
            0.003 * reference
        assert beyond[(name, "zero_offset_lsb")]["outcome"] == "pass"  # only the gain drifted
