"""A second agent, written from docs/agent-protocol.md and docs/run-directory.md alone (it
imports nothing of agent.* or app.contracts: plain JSON, base64 and the `websockets` client),
completes a run over a real uvicorn and gets a calibration. Its rig is simulated here by
arithmetic: a gyro whose z outputs follow the table rate, as a real unit's would.
"""
from __future__ import annotations

import base64
import json

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from app.services import stations

RECEIVE_TIMEOUT_S = 20.0
SAMPLE_RATE_HZ = 200.0
SAMPLES_PER_STEP = 400
# The rig's own program for the profile named "quick" (a rate test: 0, six rates, 0).
PROGRAMS = {"quick": ("rate", [0.0, -300.0, -200.0, -100.0, 100.0, 200.0, 300.0, 0.0])}
# The WIMU's channels as docs/run-directory.md lists them, kinds and units from its table.
UNITS = {"accelerometer": "g", "gyroscope": "deg/s", "magnetometer": "gauss",
         "temperature": "degC"}
CHANNELS = ([(f"acc_{a}", "accelerometer") for a in "xyz"]
            + [(f"gyro_{a}_440", "gyroscope") for a in "xyz"]
            + [(f"gyro_{a}_2000", "gyroscope") for a in "xyz"]
            + [(f"mag_{a}", "magnetometer") for a in "xyz"] + [("temp", "temperature")])
ZERO_LSB = 2048.0
SENSITIVITY_LSB_PER_DPS = 3.5  # the 440 deg/s output; the 2000 deg/s one reads 4.5 x less


class DocsAgent:
    def __init__(self, url: str, token: str) -> None:
        self.ws = connect(url, max_size=None)
        self.rng = np.random.default_rng(7)
        self.ws.send(json.dumps({"type": "hello", "protocol_version": 1, "token": token,
                                 "software_version": "docs-agent 0.1", "active_run_id": None,
                                 "pending": []}))
        self.station = self.receive("welcome")["station"]

    def receive(self, expected: str) -> dict:
        message = json.loads(self.ws.recv(timeout=RECEIVE_TIMEOUT_S))
        assert message["type"] == expected, message
        return message

    def send(self, message: dict) -> dict:
        """Send a reliable message; its ack or error frame."""
        self.ws.send(json.dumps(message))
        return json.loads(self.ws.recv(timeout=RECEIVE_TIMEOUT_S))

    @staticmethod
    def _b64(array: np.ndarray, dtype: str) -> str:
        return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode()

    def step(self, run_id: int, index: int, rate_dps: float, t0_s: float) -> dict:
        n = SAMPLES_PER_STEP
        t_s = t0_s + np.arange(n) / SAMPLE_RATE_HZ
        table = rate_dps + self.rng.normal(0, 0.05, n)
        codes = np.full((n, len(CHANNELS)), 512.0)
        for column, (name, kind) in enumerate(CHANNELS):
            if kind == "gyroscope":
                gain = SENSITIVITY_LSB_PER_DPS / (4.5 if name.endswith("2000") else 1.0)
                on_axis = name.startswith("gyro_z")
                codes[:, column] = ZERO_LSB + (gain if on_axis else 0.02) * table
        codes = np.rint(codes + self.rng.normal(0, 1.5, codes.shape)).astype(np.int16)
        samples = {"encoding": "b64-le/1", "n_samples": n, "n_channels": len(CHANNELS),
                   "t_s": self._b64(t_s, "<f8"), "table_rate_dps": self._b64(table, "<f8"),
                   "codes_dtype": "<i2", "codes": self._b64(codes, "<i2")}
        return {"type": "step", "run_id": run_id, "index": index,
                "commanded_rate_dps": rate_dps, "samples": samples,
                "extra": {"file": f"step_{index:03d}.csv", "samples": n}}

    def header(self, start: dict, stimulus: str, steps_total: int) -> dict:
        up = start["orientation"].split(",")[0]
        return {"format": "wimucal-run/1", "device_serial": start["device_serial"],
                "device_model": "DOCS-1", "stimulus": stimulus,
                "sample_rate_hz": SAMPLE_RATE_HZ, "orientation": start["orientation"],
                "aligned_axis": up[1], "aligned_sign": 1 if up[0] == "+" else -1,
                "channels": [{"name": n, "kind": k, "unit": UNITS[k]} for n, k in CHANNELS],
                "steps": [], "profile": start["profile"], "steps_total": steps_total,
                "station": self.station, "operator": start["operator"],
                "run_id": str(start["run_id"]), "radius_m": None, "centripetal_sign": None}

    def run(self) -> dict:
        start = self.receive("start")
        run_id = start["run_id"]
        stimulus, rates = PROGRAMS[start["profile"]]
        header = self.header(start, stimulus, len(rates))
        replies = [self.send({"type": "run_started", "run_id": run_id, "header": header})]
        for index, rate in enumerate(rates):
            replies.append(self.send(self.step(run_id, index, rate,
                                               index * SAMPLES_PER_STEP / SAMPLE_RATE_HZ)))
        # A step outside the plan, as a buggy rig might send: refused, named, not retryable.
        refusal = self.send(self.step(run_id, len(rates), 0.0, 100.0))
        replies.append(self.send({"type": "run_finished", "run_id": run_id,
                                  "outcome": "completed", "reason": "",
                                  "steps_total": len(rates),
                                  "header": {**header, "outcome": "completed"}}))
        return {"run_id": run_id, "replies": replies, "refusal": refusal}


@pytest.fixture
def token(session_factory):
    with session_factory() as session:
        _, token = stations.create_station(session, "docs-rig")
        session.commit()
    return token


def test_an_agent_written_from_the_docs_completes_a_run_and_gets_a_calibration(
        live_server, admin_login, token):
    agent = DocsAgent(live_server.replace("http", "ws") + "/agent/ws", token)
    api = httpx.Client(base_url=live_server, cookies=admin_login.cookies,
                       headers=admin_login.headers, timeout=30)
    created = api.post("/api/v1/runs", json={"station": "docs-rig", "device_serial": "DOCS-0001",
                                             "profile": "quick", "orientation": "+z"})
    assert created.status_code == 201, created.text
    outcome = agent.run()
    run_id = outcome["run_id"]
    assert [r["type"] for r in outcome["replies"]] == ["ack"] * 10, outcome["replies"]
    assert [r["index"] for r in outcome["replies"]] == ["started", *range(8), "finished"]
    refusal = outcome["refusal"]
    assert (refusal["type"], refusal["code"], refusal["retryable"], refusal["run_id"],
            refusal["index"]) == ("error", "outside_plan", False, run_id, 8)
    run = api.get(f"/api/v1/runs/{run_id}").json()
    assert run["status"] == "completed", run
    calibrations = {c["channel"]: c for c in
                    api.get(f"/api/v1/runs/{run_id}/calibrations").json()}
    assert calibrations["gyro_z_440"]["sensitivity"] == pytest.approx(SENSITIVITY_LSB_PER_DPS,
                                                                     rel=0.01)
    agent.ws.close()
