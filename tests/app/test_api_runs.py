"""Runs through the REST API, with a station connected to the real hub over the websocket,
started and aborted by a logged-in operator."""
from __future__ import annotations

import json

import pytest

from app.contracts.protocol import (
    PROTOCOL_VERSION,
    Hello,
    RunFinished,
    RunStarted,
    Samples,
    StepMessage,
)
from app.services import stations
from tests.fixtures.run_data import QUICK_RATES_DPS, quick_header, quick_step

BODY = {"station": "lab-a", "device_serial": "wimu-42", "profile": "quick", "orientation": "+z"}


@pytest.fixture
def token(session_factory) -> str:
    with session_factory() as session:
        _, token = stations.create_station(session, "lab-a")
        session.commit()
    return token


def _agent(client, token):
    ws = client.websocket_connect("/agent/ws")
    agent = ws.__enter__()
    agent.send_text(Hello(protocol_version=PROTOCOL_VERSION, token=token).to_json())
    assert json.loads(agent.receive_text())["type"] == "welcome"
    return ws, agent


def _send(agent, message) -> dict:
    agent.send_text(message.to_json())
    return json.loads(agent.receive_text())


def test_run_started_by_api_completes_with_calibrations(client_as, token):
    client = client_as("operator", "ann")
    ws, agent = _agent(client, token)
    try:
        response = client.post("/api/v1/runs", json=BODY)
        assert response.status_code == 201, response.text
        run = response.json()
        assert run["status"] == "queued" and run["device_serial"] == "WIMU-42"
        start = json.loads(agent.receive_text())
        assert start == {"type": "start", "run_id": run["id"], "profile": "quick",
                         "device_serial": "WIMU-42", "orientation": "+z,+x", "radius_m": None,
                         "operator": "ann"}
        assert _send(agent, RunStarted(run_id=run["id"], header=quick_header("WIMU-42"))) \
            == {"type": "ack", "run_id": run["id"], "index": "started"}
        assert client.post("/api/v1/runs", json=BODY).status_code == 409  # busy
        for index in range(len(QUICK_RATES_DPS)):
            step = quick_step(index)
            samples = Samples.from_arrays(step["t_s"], step["table_rate_dps"], step["codes"])
            ack = _send(agent, StepMessage(run_id=run["id"], index=index, samples=samples,
                                           commanded_rate_dps=step["commanded_rate_dps"]))
            assert ack["index"] == index
        assert _send(agent, RunFinished(run_id=run["id"], outcome="completed",
                                        steps_total=6))["index"] == "finished"
    finally:
        ws.__exit__(None, None, None)
    detail = client.get(f"/api/v1/runs/{run['id']}").json()
    assert detail["status"] == "completed" and len(detail["steps"]) == 6
    assert detail["steps"][1]["commanded_rate_dps"] == -300.0
    channels = {c["channel"]: c for c in detail["calibrations"]}
    assert channels["gyro_z_440"]["role"] == "aligned"
    assert channels["gyro_z_440"]["qa_state"] == "pending"
    csv_text = client.get(f"/api/v1/runs/{run['id']}/steps/2/samples?format=csv").text
    assert csv_text.splitlines()[0].startswith("t_s,table_rate_dps,acc_x")
    assert len(csv_text.splitlines()) == 201
    samples = client.get(f"/api/v1/runs/{run['id']}/steps/2/samples").json()
    assert samples["codes"] == quick_step(2)["codes"].tolist()


def test_start_on_offline_station_is_409_and_the_run_is_kept_as_error(client_as, token):
    client = client_as("operator")
    response = client.post("/api/v1/runs", json=BODY)
    assert response.status_code == 409
    assert "offline" in response.json()["detail"]
    runs = client.get("/api/v1/runs", params={"station": "lab-a"}).json()
    assert [(r["status"], r["reason"].startswith("not started")) for r in runs] == \
        [("error", True)]
    assert client.post(f"/api/v1/runs/{runs[0]['id']}/abort").status_code == 409


def test_abort_reaches_the_station(client_as, token):
    client = client_as("operator")
    ws, agent = _agent(client, token)
    try:
        run = client.post("/api/v1/runs", json=BODY).json()
        json.loads(agent.receive_text())  # start
        response = client.post(f"/api/v1/runs/{run['id']}/abort", json={"reason": "jammed"})
        # Asked, not yet done: the answer says where it leads, and keeps the operator's reason.
        assert response.status_code == 202
        assert (response.json()["status"], response.json()["leads_to"],
                response.json()["abort_reason"]) == ("queued", "aborted", "jammed")
        assert json.loads(agent.receive_text()) == {"type": "abort", "run_id": run["id"],
                                                    "reason": "jammed"}
        assert client.get(f"/api/v1/runs/{run['id']}").json()["abort_reason"] == "jammed"
    finally:
        ws.__exit__(None, None, None)


@pytest.mark.parametrize("change, status, words", [
    ({"station": "nowhere"}, 404, "no station named 'nowhere'"),
    ({"profile": "fast"}, 404, "expected one of"),
    ({"device_serial": "bad serial!"}, 422, "1-32 characters"),
    ({"orientation": "sideways"}, 422, "orientation"),
    ({"profile": "acctst"}, 422, "radius_m"),
    ({"radius_m": 0}, 422, "greater than 0"),
    ({"colour": "red"}, 422, "Extra inputs"),
])
def test_create_run_errors_say_what_was_expected(client_as, token, change, status, words):
    client = client_as("operator")
    response = client.post("/api/v1/runs", json={**BODY, **change})
    assert response.status_code == status
    assert words in json.dumps(response.json())


def test_unknown_run_and_step_are_404(client_as, completed_run):
    client = client_as("qa")
    assert client.get("/api/v1/runs/999").json() == {"detail": "no run with id 999"}
    run_id = completed_run()
    assert client.get(f"/api/v1/runs/{run_id}/steps/17/samples").status_code == 404
    assert client.get(f"/api/v1/runs/{run_id}/steps").json()[0]["n_samples"] == 200
