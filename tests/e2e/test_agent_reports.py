"""What a station reports is always acknowledged, and a revoked station is dropped: over a real
uvicorn on loopback with the `websockets` client, on both databases.

- A run aborted on the server while its station was offline: the agent's later run_started,
  steps and run_finished ("completed") are all acked; the steps and the final header (packet
  counts) are stored, the server's "aborted" is kept, and the disagreement is in the run's
  reason and in one "station-report" audit event, however often the agent resends.
- Revoking a station through the API drops its connected agent with close code 4001
  "station revoked"; a station revoked in another process (the CLI) is dropped at its next
  stored message.
"""
from __future__ import annotations

import json

import httpx
import pytest
from sqlalchemy import func, select
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from app.contracts.protocol import (
    CLOSE_BAD_TOKEN,
    PROTOCOL_VERSION,
    Ack,
    Hello,
    RunFinished,
    RunStarted,
    ack_subject,
    parse_server_message,
)
from app.models import AuditEvent, Run, Step
from app.services import profiles, runs, stations
from tests.e2e.test_agent_ws import _step_message
from tests.fixtures.run_data import QUICK_RATES_DPS, quick_header

RECEIVE_TIMEOUT_S = 10.0
STATION = "lab-1"
SERIAL = "WIMU-0001"


@pytest.fixture
def station_run(session_factory):
    """(station token, id of a queued quick run on it)."""
    with session_factory() as session:
        profiles.sync_profiles(session)
        _, token = stations.create_station(session, STATION)
        run = runs.create_run(session, station_name=STATION, device_serial=SERIAL,
                              profile_name="quick", orientation="+z", radius_m=None,
                              operator="tester")
        session.commit()
        return token, run.id


def _agent(live_server: str, token: str):
    ws = connect(live_server.replace("http", "ws") + "/agent/ws", max_size=None)
    ws.send(Hello(protocol_version=PROTOCOL_VERSION, token=token).to_json())
    assert parse_server_message(ws.recv(timeout=RECEIVE_TIMEOUT_S)).type == "welcome"
    return ws


def _admin(live_server: str, login) -> httpx.Client:
    return httpx.Client(base_url=live_server, cookies=login.cookies, headers=login.headers,
                        timeout=30)


def _sent_and_acked(ws, messages) -> None:
    for message in messages:
        ws.send(message.to_json())
    replies = [parse_server_message(ws.recv(timeout=RECEIVE_TIMEOUT_S)) for _ in messages]
    assert replies == [Ack(run_id=m.run_id, index=ack_subject(m)) for m in messages]


def test_a_run_aborted_while_the_station_was_offline_still_takes_its_report(
        live_server, admin_login, station_run, session_factory):
    token, run_id = station_run
    with _admin(live_server, admin_login) as admin:  # admins may do what operators may
        aborted = admin.post(f"/api/v1/runs/{run_id}/abort", json={"reason": "lunch"})
        assert aborted.status_code == 200, aborted.text
        assert (aborted.json()["status"], aborted.json()["leads_to"],
                aborted.json()["abort_reason"]) == ("aborted", "aborted", "lunch")
    header = quick_header(SERIAL)  # packets: 1200 accepted, 3 rejected
    started = RunStarted(run_id=run_id, header={k: v for k, v in header.items()
                                                 if k != "packets"})
    steps = [_step_message(run_id, i) for i in range(len(QUICK_RATES_DPS))]
    finished = RunFinished(run_id=run_id, outcome="completed", steps_total=len(steps),
                           header=header)
    with _agent(live_server, token) as ws:
        _sent_and_acked(ws, [started, *steps, finished])
    with _agent(live_server, token) as ws:  # the acks were lost: everything comes again
        _sent_and_acked(ws, [started, steps[0], finished, finished])
    with session_factory() as session:
        run = session.get(Run, run_id)
        assert run.status == "aborted"
        assert run.reason.startswith("lunch (station offline:")
        assert run.reason.endswith("; aborted on the server before the station reported; the "
                                   "station reported completed with 6 steps")
        assert (run.packets_accepted, run.packets_rejected) == (1200, 3)
        assert run.header == header
        assert session.scalar(select(func.count()).select_from(Step)
                              .where(Step.run_id == run_id)) == len(steps)
        reports = session.scalars(select(AuditEvent).where(
            AuditEvent.action == "station-report")).all()
        assert [(e.actor, e.subject, e.detail["server_outcome"], e.detail["station_outcome"])
                for e in reports] == [(STATION, f"run:{run_id}", "aborted", "completed")]


def _closed(ws) -> ConnectionClosed:
    error = json.loads(ws.recv(timeout=RECEIVE_TIMEOUT_S))
    assert error == {"type": "error", "code": "bad_token", "retryable": False,
                     "message": "station revoked", "run_id": None, "index": None}
    with pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=RECEIVE_TIMEOUT_S)
    return closed.value


def test_revoking_a_station_drops_its_agent_with_4001(live_server, admin_login, station_run,
                                                      app):
    token, _ = station_run
    with _agent(live_server, token) as ws, _admin(live_server, admin_login) as admin:
        assert list(app.state.hub.online_stations()) == [STATION]
        revoked = admin.post(f"/api/v1/stations/{STATION}/revoke")
        assert revoked.status_code == 200, revoked.text
        closed = _closed(ws)
        assert (closed.rcvd.code, closed.rcvd.reason) == (CLOSE_BAD_TOKEN, "station revoked")
        assert app.state.hub.online_stations() == {}
        stations_listed = admin.get("/api/v1/stations").json()
        assert [(s["name"], s["online"]) for s in stations_listed] == [(STATION, False)]


def test_a_station_revoked_elsewhere_is_dropped_at_its_next_message(live_server, station_run,
                                                                   session_factory):
    token, run_id = station_run
    with _agent(live_server, token) as ws:
        with session_factory() as session:  # as `wimucal station revoke` does, in its process
            stations.revoke_station(session, STATION)
            session.commit()
        ws.send(RunStarted(run_id=run_id, header=quick_header(SERIAL)).to_json())
        closed = _closed(ws)
        assert (closed.rcvd.code, closed.rcvd.reason) == (CLOSE_BAD_TOKEN, "station revoked")
    with session_factory() as session:
        assert session.get(Run, run_id).header is None  # nothing stored from a revoked station
