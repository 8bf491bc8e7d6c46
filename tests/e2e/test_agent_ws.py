"""The server's side of the link, `/agent/ws`, spoken to by hand over the real app.

Runs on both databases (the server tests' fixtures, through tests/e2e/conftest.py): the hello's
refusals and their close codes, storage with acks after commit, resends acknowledged without a
second copy, refusals on the wire, commands and busy stations, and the live feed.
"""
from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest
from sqlalchemy import func, select
from starlette.websockets import WebSocketDisconnect

from app.contracts.protocol import (
    CLOSE_BAD_HELLO,
    CLOSE_BAD_TOKEN,
    CLOSE_BAD_VERSION,
    CLOSE_REPLACED,
    MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    Ack,
    Hello,
    RunFinished,
    RunStarted,
    Samples,
    Start,
    Status,
    StepMessage,
    Welcome,
    ack_subject,
    parse_server_message,
)
from app.models import Calibration, Run, Step
from app.services import profiles, runs, stations
from app.services.hub_events import HubEvent, RunFinal, RunSnapshot, StepStored
from tests.fixtures.run_data import QUICK_RATES_DPS, quick_header, quick_step


def _station(app, name: str = "lab-1") -> str:
    with app.state.session_factory() as session:
        _, token = stations.create_station(session, name)
        session.commit()
    return token


def _queued_run(app, station: str = "lab-1", serial: str = "WIMU-0001") -> int:
    with app.state.session_factory() as session:
        profiles.sync_profiles(session)
        run = runs.create_run(session, station_name=station, device_serial=serial,
                              profile_name="quick", orientation="+z", radius_m=None,
                              operator="tester")
        session.commit()
        return run.id


def _hello(token: str, **changes) -> str:
    return Hello(protocol_version=PROTOCOL_VERSION, token=token, **changes).to_json()


@contextlib.contextmanager
def _agent(client, token: str, **hello):
    """A hand-driven agent connection, welcomed; closed however the test ends."""
    with client.websocket_connect("/agent/ws") as session:
        session.send_text(_hello(token, **hello))
        welcome = parse_server_message(session.receive_text())
        assert isinstance(welcome, Welcome)
        yield session, welcome


def _step_message(run_id: int, index: int) -> StepMessage:
    kwargs = quick_step(index)
    return StepMessage(run_id=run_id, index=index, commanded_rate_dps=kwargs["commanded_rate_dps"],
                       samples=Samples.from_arrays(kwargs["t_s"], kwargs["table_rate_dps"],
                                                   kwargs["codes"]))


def _refusal(client, frame: str) -> WebSocketDisconnect:
    with client.websocket_connect("/agent/ws") as ws:
        ws.send_text(frame)
        error = parse_server_message(ws.receive_text())
        assert error.type == "error"
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_text()
    assert info.value.reason in error.message or error.message.startswith(info.value.reason)
    return info.value


def test_bad_token_version_and_first_message_are_refused_with_close_codes(client, app):
    token = _station(app)
    assert _refusal(client, _hello("wrong")).code == CLOSE_BAD_TOKEN
    closed = _refusal(client, json.dumps({"type": "hello", "protocol_version": 99,
                                          "token": token}))
    assert closed.code == CLOSE_BAD_VERSION and "this server speaks 1" in closed.reason
    closed = _refusal(client, Status(state="RUN").to_json())
    assert closed.code == CLOSE_BAD_HELLO and "expected a hello first" in closed.reason
    assert _refusal(client, _hello(token, station_name="lab-2")).code == CLOSE_BAD_TOKEN


def test_a_run_is_stored_acked_after_commit_and_resends_are_not_stored_twice(client, app):
    token = _station(app)
    run_id = _queued_run(app)
    messages = [RunStarted(run_id=run_id, header=quick_header("WIMU-0001")),
                *(_step_message(run_id, i) for i in range(len(QUICK_RATES_DPS)))]
    finished = RunFinished(run_id=run_id, outcome="completed", steps_total=len(QUICK_RATES_DPS))
    with _agent(client, token) as (session, welcome):
        assert welcome.station == "lab-1"
        for message in messages + messages[1:3]:  # two resends of steps already stored
            session.send_text(message.to_json())
        acks = [parse_server_message(session.receive_text()) for _ in range(len(messages) + 2)]
        assert acks == [Ack(run_id=run_id, index="started"),
                        *(Ack(run_id=run_id, index=i)
                          for i in [*range(len(QUICK_RATES_DPS)), 0, 1])]
        for message in (finished, finished, messages[0]):  # late resends are acked again
            session.send_text(message.to_json())
            assert parse_server_message(session.receive_text()) == Ack(
                run_id=run_id, index=ack_subject(message))
    with app.state.session_factory() as db:
        assert db.get(Run, run_id).status == "completed"
        assert db.scalar(select(func.count()).select_from(Step)
                         .where(Step.run_id == run_id)) == len(QUICK_RATES_DPS)
        assert db.scalar(select(func.count()).select_from(Calibration)
                         .where(Calibration.run_id == run_id)) > 0


def test_a_run_finished_sent_right_behind_its_steps_is_stored_after_all_of_them(client, app):
    """Several steps of one connection are stored at once (agent_gateway.STEPS_IN_FLIGHT); a
    run_finished read while they are still being stored waits for them, so the run's analysis
    sees every step: it is completed, not incomplete."""
    token = _station(app)
    run_id = _queued_run(app)
    messages = [RunStarted(run_id=run_id, header=quick_header("WIMU-0001")),
                *(_step_message(run_id, i) for i in range(len(QUICK_RATES_DPS))),
                RunFinished(run_id=run_id, outcome="completed", steps_total=len(QUICK_RATES_DPS))]
    with _agent(client, token) as (session, _):
        session.send_text(messages[0].to_json())
        assert parse_server_message(session.receive_text()) == Ack(run_id=run_id, index="started")
        for message in messages[1:]:  # no ack awaited: a backlog, as after an outage
            session.send_text(message.to_json())
        answers = [parse_server_message(session.receive_text()) for _ in messages[1:]]
    assert answers == [Ack(run_id=run_id, index=ack_subject(m)) for m in messages[1:]]
    with app.state.session_factory() as db:
        run = db.get(Run, run_id)
        assert run.status == "completed", run.reason
        assert db.scalar(select(func.count()).select_from(Calibration)
                         .where(Calibration.run_id == run_id)) > 0


def test_bad_and_foreign_messages_are_refused_on_the_wire_and_not_acked(client, app):
    token = _station(app)
    _station(app, "lab-2")
    foreign_run = _queued_run(app, station="lab-2")
    with _agent(client, token) as (session, _):
        session.send_text('{"type": "step", "run_id": 1}')
        error = parse_server_message(session.receive_text())
        assert error.type == "error" and "samples: Field required" in error.message
        session.send_text(json.dumps({"type": "run_started", "run_id": 1,
                                      "header": {"pad": "x" * MAX_MESSAGE_BYTES}}))
        error = parse_server_message(session.receive_text())
        assert f"exceeds the limit of {MAX_MESSAGE_BYTES} bytes" in error.message
        session.send_text(RunStarted(run_id=foreign_run, header=quick_header("A")).to_json())
        assert "belongs to station 'lab-2'" in parse_server_message(
            session.receive_text()).message
        session.send_text(RunStarted(run_id=99_999, header=quick_header("A")).to_json())
        assert "no run with id 99999" in parse_server_message(session.receive_text()).message
        session.send_bytes(b"\x00\x01")
        assert "binary frame" in parse_server_message(session.receive_text()).message
    with app.state.session_factory() as db:
        assert db.get(Run, foreign_run).status == "queued"


def test_start_reaches_the_station_and_a_busy_or_offline_station_is_refused(client_as, app):
    client = client_as("operator")
    token = _station(app)
    body = {"station": "lab-1", "device_serial": "WIMU-9", "profile": "quick",
            "orientation": "+z"}
    offline = client.post("/api/v1/runs", json=body)
    assert offline.status_code == 409 and "offline" in offline.json()["detail"]
    with _agent(client, token) as (session, _):
        created = client.post("/api/v1/runs", json=body)
        assert created.status_code == 201, created.text
        start = parse_server_message(session.receive_text())
        assert isinstance(start, Start)
        assert (start.run_id, start.profile, start.device_serial, start.radius_m) == (
            created.json()["id"], "quick", "WIMU-9", None)
        busy = client.post("/api/v1/runs", json=body)
        assert busy.status_code == 409 and "busy" in busy.json()["detail"]
        abort = client.post(f"/api/v1/runs/{start.run_id}/abort", json={"reason": "test over"})
        assert abort.status_code == 202, abort.text  # asked; the station's report closes it
        assert abort.json()["leads_to"] == "aborted"
        assert parse_server_message(session.receive_text()).model_dump() == {
            "type": "abort", "run_id": start.run_id, "reason": "test over"}


def test_a_second_connection_with_the_same_token_replaces_the_first(client, app):
    token = _station(app)
    with _agent(client, token) as (first, _):
        with _agent(client, token) as (second, _):
            assert parse_server_message(first.receive_text()).type == "error"
            with pytest.raises(WebSocketDisconnect) as info:
                first.receive_text()
            assert info.value.code == CLOSE_REPLACED
            assert list(app.state.hub.online_stations()) == ["lab-1"]


def test_live_feed_gives_a_snapshot_per_step_deltas_and_a_final_event(client, app):
    token = _station(app)
    run_id = _queued_run(app)
    hub = app.state.hub
    events: list[HubEvent] = []

    async def watch():
        async for event in hub.subscribe(run_id=run_id):
            events.append(event)

    watcher = client.portal.start_task_soon(watch)
    with _agent(client, token) as (session, _):
        session.send_text(RunStarted(run_id=run_id, header=quick_header("WIMU-0001")).to_json())
        session.send_text(Status(run_id=run_id, state="RUN", step_index=0).to_json())
        session.send_text(Status(run_id=run_id, state="RUN", step_index=1).to_json())
        for i in range(2):
            session.send_text(_step_message(run_id, i).to_json())
        session.send_text(RunFinished(run_id=run_id, outcome="aborted", reason="e-stop pressed",
                                      steps_total=2).to_json())
        for _ in range(4):
            session.receive_text()  # the acks
        watcher.result(timeout=10)
    kinds = [e.type for e in events]
    assert kinds[0] == "snapshot" and kinds[-1] == "final"
    assert kinds.count("step") == 2 and "run_started" in kinds
    step = next(e for e in events if isinstance(e, StepStored))
    assert step.n_samples == 200 and step.mean_lsb["gyro_z_440"] == pytest.approx(
        np.mean(quick_step(0)["codes"][:, 5]))
    final = events[-1]
    assert isinstance(final, RunFinal)
    assert final.outcome == "aborted" and final.reason == "e-stop pressed"

    async def late():
        return [event async for event in hub.subscribe(run_id=run_id)]

    late_events = client.portal.call(late)
    assert [e.type for e in late_events] == ["snapshot", "final"]
    assert isinstance(late_events[0], RunSnapshot) and len(late_events[0].steps) == 2


def test_a_run_met_mid_way_is_fed_live_from_its_stored_header(client, app):
    """After a server restart the hub meets a running run whose run_started the previous
    process stored: its steps are described from the database, and the station stays
    connected (a live feed that knew no channels once ended the link at every step)."""
    token = _station(app)
    run_id = _queued_run(app)
    with app.state.session_factory() as session:  # what the server before the restart stored
        runs.mark_started(session, run_id, quick_header("WIMU-0001"))
        session.commit()
    hub = app.state.hub
    events: list[HubEvent] = []

    async def watch():
        async for event in hub.subscribe(run_id=run_id):
            events.append(event)

    watcher = client.portal.start_task_soon(watch)
    try:
        with _agent(client, token, active_run_id=run_id) as (session, _):
            for i in range(2):
                session.send_text(_step_message(run_id, i).to_json())
                assert parse_server_message(session.receive_text()) == Ack(run_id=run_id,
                                                                          index=i)
            session.send_text(RunFinished(run_id=run_id, outcome="aborted", reason="operator",
                                          steps_total=2).to_json())
            assert parse_server_message(session.receive_text()) == Ack(run_id=run_id,
                                                                      index="finished")
            watcher.result(timeout=10)
    finally:
        watcher.cancel()  # a failed exchange leaves the watcher waiting for a final event
    steps = [e for e in events if isinstance(e, StepStored)]
    assert [e.index for e in steps] == [0, 1]
    assert steps[1].mean_lsb["gyro_z_440"] == pytest.approx(
        np.mean(quick_step(1)["codes"][:, 5]))
    assert isinstance(events[-1], RunFinal)
