"""Issue 15's cases: what is stored never contradicts the run, and every refusal names its
message with a stable code and whether resending can help. Over the real app on both databases.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from sqlalchemy import func, select
from starlette.websockets import WebSocketDisconnect

from app.contracts.protocol import ERROR_CODES, RunFinished, RunStarted, Samples, StepMessage
from app.models import Run, Step
from tests.e2e.test_agent_ws import _agent, _queued_run, _station, _step_message
from tests.fixtures.run_data import QUICK_RATES_DPS, quick_header, quick_step

SERIAL = "WIMU-0001"


def _send(session, message) -> dict:
    session.send_text(message if isinstance(message, str) else message.to_json())
    return json.loads(session.receive_text())


def _refused(reply: dict, code: str, run_id: int, index) -> str:
    assert reply["type"] == "error", reply
    assert (reply["code"], reply["run_id"], reply["index"]) == (code, run_id, index), reply
    assert reply["retryable"] is ERROR_CODES[code]
    return reply["message"]


def _stored_steps(app, run_id: int) -> list[int]:
    with app.state.session_factory() as db:
        return list(db.scalars(select(Step.index).where(Step.run_id == run_id)
                               .order_by(Step.index)))


def _step(run_id: int, index: int, t_s=None, codes=None, **extra) -> StepMessage:
    kwargs = quick_step(min(index, len(QUICK_RATES_DPS) - 1))
    t_s = kwargs["t_s"] if t_s is None else t_s
    codes = kwargs["codes"][:len(t_s)] if codes is None else codes
    return StepMessage(run_id=run_id, index=index, commanded_rate_dps=0.0,
                       samples=Samples.from_arrays(t_s, kwargs["table_rate_dps"][:len(t_s)],
                                                   codes), extra=extra)


@pytest.fixture
def started(client, app):
    """A connected agent whose run (quick: 8 planned steps) has its run_started stored."""
    token = _station(app)
    run_id = _queued_run(app)
    with _agent(client, token) as (session, _):
        assert _send(session, RunStarted(run_id=run_id, header=quick_header(SERIAL)))["type"] \
            == "ack"
        yield session, run_id


def test_a_step_outside_the_plan_is_refused_for_good(started, app):
    session, run_id = started
    message = _refused(_send(session, _step(run_id, 50)), "outside_plan", run_id, 50)
    assert "plans steps 0..7" in message
    assert _stored_steps(app, run_id) == []


def test_a_step_before_run_started_is_refused_until_it_is_stored(client, app):
    token = _station(app)
    run_id = _queued_run(app)
    with _agent(client, token) as (session, _):
        _refused(_send(session, _step_message(run_id, 0)), "before_start", run_id, 0)
        _refused(_send(session, RunFinished(run_id=run_id, outcome="completed", steps_total=1)),
                 "before_start", run_id, "finished")
        assert _stored_steps(app, run_id) == []
        _send(session, RunStarted(run_id=run_id, header=quick_header(SERIAL)))
        assert _send(session, _step_message(run_id, 0)) == {"type": "ack", "run_id": run_id,
                                                            "index": 0}


def test_a_run_finished_with_a_header_gives_a_header_less_run_its_header(client, app):
    token = _station(app)
    run_id = _queued_run(app)
    final = {**quick_header(SERIAL), "outcome": "error", "reason": "agent restarted"}
    with _agent(client, token) as (session, _):
        bad = {**final, "device_serial": "OTHER"}
        _refused(_send(session, RunFinished(run_id=run_id, outcome="error", steps_total=0,
                                            header=bad)), "header_mismatch", run_id, "finished")
        assert _send(session, RunFinished(run_id=run_id, outcome="error", steps_total=0,
                                          header=final))["type"] == "ack"
    with app.state.session_factory() as db:
        assert db.get(Run, run_id).header == final


def test_a_run_the_server_refused_to_start_takes_nothing(client_as, app):
    client = client_as("operator")
    token = _station(app)
    created = client.post("/api/v1/runs", json={"station": "lab-1", "device_serial": SERIAL,
                                                "profile": "quick", "orientation": "+z"})
    assert created.status_code == 409  # the station is offline
    with app.state.session_factory() as db:
        run = db.scalars(select(Run)).one()
        run_id, reason = run.id, run.reason
    with _agent(client, token) as (session, _):
        _refused(_send(session, RunStarted(run_id=run_id, header=quick_header(SERIAL))),
                 "run_not_started", run_id, "started")
        _refused(_send(session, _step_message(run_id, 0)), "run_not_started", run_id, 0)
        _refused(_send(session, RunFinished(run_id=run_id, outcome="completed", steps_total=1)),
                 "run_not_started", run_id, "finished")
    with app.state.session_factory() as db:
        run = db.get(Run, run_id)
        assert (run.header, run.reason, run.status) == (None, reason, "error")
    assert _stored_steps(app, run_id) == []


def test_the_header_is_immutable_once_stored_and_an_identical_resend_is_acked(started, app):
    session, run_id = started
    assert _send(session, _step_message(run_id, 0))["type"] == "ack"
    other = {**quick_header("WIMU-0002"), "channels": quick_header(SERIAL)["channels"][:3]}
    _refused(_send(session, RunStarted(run_id=run_id, header=other)), "header_mismatch",
             run_id, "started")
    changed = {**quick_header(SERIAL), "device_model": "WIMU-T2"}
    _refused(_send(session, RunStarted(run_id=run_id, header=changed)), "header_conflict",
             run_id, "started")
    assert _send(session, RunStarted(run_id=run_id, header=quick_header(SERIAL)))["type"] \
        == "ack"
    assert _send(session, _step_message(run_id, 1))["type"] == "ack"
    with app.state.session_factory() as db:
        assert db.get(Run, run_id).header == quick_header(SERIAL)


def test_a_duplicate_step_with_a_changed_extra_is_refused(started, app):
    session, run_id = started
    assert _send(session, _step(run_id, 0, file="step_000.csv"))["type"] == "ack"
    assert _send(session, _step(run_id, 0, file="step_000.csv"))["type"] == "ack"
    _refused(_send(session, _step(run_id, 0, file="step_999.csv")), "step_conflict", run_id, 0)


@pytest.mark.parametrize("change, code, words", [
    ({"format": "wimucal-run/2"}, "bad_header", "format"),
    ({"device_serial": "SOMEONE-ELSE"}, "header_mismatch", "device_serial"),
    ({"sample_rate_hz": -5}, "bad_header", "sample_rate_hz"),
    ({"sample_rate_hz": "200"}, "bad_header", "sample_rate_hz"),
    ({"channels": [{"name": "acc_x", "kind": "banana", "unit": "g"}]}, "bad_header", "kind"),
    ({"channels": [{"name": "acc_x", "kind": "accelerometer", "unit": "m/s2"}]}, "bad_header",
     "'g', not 'm/s2'"),
    ({"orientation": "up"}, "bad_header", "orientation"),
    ({"aligned_axis": "x"}, "bad_header", "aligned_axis"),
    ({"station": "lab-9"}, "header_mismatch", "station"),
    ({"steps_total": 6}, "header_mismatch", "steps_total"),
    ({"colour": "red"}, "bad_header", "colour"),
    ({"alignment_deg": -0.5}, "bad_header", "alignment_deg"),
])
def test_a_header_that_breaks_the_schema_or_contradicts_its_run_is_refused(
        client, app, change, code, words):
    token = _station(app)
    run_id = _queued_run(app)
    with _agent(client, token) as (session, _):
        reply = _send(session, RunStarted(run_id=run_id, header={**quick_header(SERIAL),
                                                                 **change}))
        assert words in _refused(reply, code, run_id, "started")
    with app.state.session_factory() as db:
        assert db.get(Run, run_id).header is None


def test_the_stations_uncertainty_settings_travel_in_the_header(client, app):
    token = _station(app)
    run_id = _queued_run(app)
    settings = {"radius_tolerance_m": 0.2e-3, "rate_accuracy_ppm": 20.0, "alignment_deg": 0.1}
    with _agent(client, token) as (session, _):
        reply = _send(session, RunStarted(run_id=run_id, header={**quick_header(SERIAL),
                                                                 **settings}))
        assert reply["type"] == "ack", reply
    with app.state.session_factory() as db:
        stored = db.get(Run, run_id).header
    assert {key: stored[key] for key in settings} == settings


def test_samples_must_agree_with_their_counts_and_time_must_increase(started, app):
    session, run_id = started
    n = 200
    t_s = np.arange(n) / 200.0
    codes = np.zeros((n, 13), dtype=np.int64)
    assert "declares 199 samples" in _refused(
        _send(session, _step(run_id, 0, t_s=t_s, codes=codes, samples=199)), "bad_step",
        run_id, 0)
    assert "time does not increase" in _refused(
        _send(session, _step(run_id, 1, t_s=t_s[::-1].copy(), codes=codes)), "bad_step",
        run_id, 1)
    assert "no samples" in _refused(
        _send(session, _step(run_id, 2, t_s=t_s[:0], codes=codes[:0])), "bad_step", run_id, 2)
    assert "channels" in _refused(
        _send(session, _step(run_id, 3, t_s=t_s, codes=codes[:, :4])), "bad_step", run_id, 3)
    assert _stored_steps(app, run_id) == []


def test_a_string_for_an_integer_is_refused_and_the_live_connection_stays(client, app):
    token = _station(app)
    run_id = _queued_run(app)
    with _agent(client, token) as (live, _):
        with client.websocket_connect("/agent/ws") as other:
            other.send_text(json.dumps({"type": "hello", "protocol_version": "1",
                                        "token": token}))
            error = json.loads(other.receive_text())
            assert error["code"] == "bad_hello" and "protocol_version" in error["message"]
            with pytest.raises(WebSocketDisconnect):
                other.receive_text()
        assert list(app.state.hub.online_stations()) == ["lab-1"]
        bad = json.dumps({"type": "step", "run_id": run_id, "index": "3"})
        _refused(_send(live, bad), "malformed", run_id, None)
        _refused(_send(live, json.dumps({"type": "run_started", "run_id": run_id,
                                         "header": "x"})), "malformed", run_id, "started")
        assert _send(live, RunStarted(run_id=run_id, header=quick_header(SERIAL)))["type"] \
            == "ack"


def test_unknown_and_foreign_runs_are_named_in_the_refusal(client, app):
    token = _station(app)
    _station(app, "lab-2")
    foreign = _queued_run(app, station="lab-2")
    with _agent(client, token) as (session, _):
        _refused(_send(session, RunStarted(run_id=foreign, header=quick_header(SERIAL))),
                 "foreign_run", foreign, "started")
        _refused(_send(session, _step_message(99_999, 2)), "unknown_run", 99_999, 2)


def test_a_run_whose_channels_give_no_calibration_says_why(client_as, app):
    token = _station(app)
    run_id = _queued_run(app)
    header = quick_header(SERIAL)
    header["channels"] = [c for c in header["channels"] if c["kind"] != "gyroscope"]
    gyros = [i for i, c in enumerate(quick_header(SERIAL)["channels"])
             if c["kind"] == "gyroscope"]
    client = client_as("qa")
    with _agent(client, token) as (agent, _):
        assert _send(agent, RunStarted(run_id=run_id, header=header))["type"] == "ack"
        for i in range(len(QUICK_RATES_DPS)):
            kwargs = quick_step(i)
            codes = np.delete(kwargs["codes"], gyros, axis=1)
            assert _send(agent, StepMessage(
                run_id=run_id, index=i, commanded_rate_dps=kwargs["commanded_rate_dps"],
                samples=Samples.from_arrays(kwargs["t_s"], kwargs["table_rate_dps"],
                                            codes)))["type"] == "ack"
        assert _send(agent, RunFinished(run_id=run_id, outcome="completed",
                                        steps_total=len(QUICK_RATES_DPS)))["type"] == "ack"
    with app.state.session_factory() as db:
        run = db.get(Run, run_id)
        assert run.status == "completed"
        assert run.reason.startswith("no calibration: a rate run calibrates its gyroscope")
        assert db.scalar(select(func.count()).select_from(Step)
                         .where(Step.run_id == run_id)) == len(QUICK_RATES_DPS)
    again = client.post(f"/api/v1/runs/{run_id}/calibrations", json={"method": "robust"})
    assert again.status_code == 409 and "no calibration" in again.json()["detail"]
