"""Malformed, oversized, wrong-type and wrong-version messages on the real /agent/ws (uvicorn
on loopback, the `websockets` client): each gets an error message or a close with a reason,
nothing from a bad message is stored, and a valid message afterwards is still acknowledged."""
from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import func, select
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from app.contracts.protocol import (
    CLOSE_BAD_HELLO,
    CLOSE_BAD_TOKEN,
    CLOSE_BAD_VERSION,
    MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION,
)
from app.models import Run, Step
from app.services import profiles, runs, stations
from tests.fixtures.run_data import quick_header

RECEIVE_TIMEOUT_S = 5.0
STATION = "ws-fuzz"


@pytest.fixture
def station(session_factory):
    """(token, id of a queued run on the station)."""
    with session_factory() as session:
        profiles.sync_profiles(session)
        _station, token = stations.create_station(session, STATION)
        run = runs.create_run(session, station_name=STATION, device_serial="WIMU-WS1",
                              profile_name="quick", orientation="+z", radius_m=None,
                              operator="tester")
        session.commit()
        return token, run.id


def _open(live_server, token, version=PROTOCOL_VERSION):
    ws = connect(live_server.replace("http", "ws") + "/agent/ws", max_size=None)
    ws.send(json.dumps({"type": "hello", "protocol_version": version, "token": token}))
    return ws


def _reply(ws) -> dict:
    return json.loads(ws.recv(timeout=RECEIVE_TIMEOUT_S))


def _still_acknowledges(ws, run_id) -> list[dict]:
    """A valid run_started (a resend is acknowledged again) gets its ack; the replies that
    came before it (to earlier messages) are returned."""
    ws.send(json.dumps({"type": "run_started", "run_id": run_id,
                        "header": quick_header("WIMU-WS1")}))
    earlier = []
    while (reply := _reply(ws)) != {"type": "ack", "run_id": run_id, "index": "started"}:
        earlier.append(reply)
    return earlier


def _stored_steps(session_factory) -> int:
    with session_factory() as session:
        return session.scalar(select(func.count()).select_from(Step))


SAMPLES = {"encoding": "b64-le/1", "n_samples": 1, "n_channels": 1, "t_s": "AAAAAAAAAAA=",
           "table_rate_dps": "AAAAAAAAAAA=", "codes_dtype": "<i2", "codes": "AAA="}

# (case, frame, what the error must say)
BAD_FRAMES = [
    ("not json", "{nope", "not valid JSON"),
    ("binary frame", b"\x00\x01", "expected a JSON text frame"),
    ("array", "[1, 2]", "expected a JSON object with a 'type' field"),
    ("no type", '{"run_id": 1}', "'type' field"),
    ("unknown type", '{"type": "format_disk"}', "format_disk"),
    ("wrong type of field", '{"type": "step", "run_id": "one", "index": 0, '
     '"commanded_rate_dps": 0, "samples": {}}', "run_id"),
    ("extra field", json.dumps({"type": "status", "state": "idle", "rm": "-rf"}), "rm"),
    ("negative index", json.dumps({"type": "step", "run_id": 1, "index": -1,
                                   "commanded_rate_dps": 0, "samples": SAMPLES}), "index"),
    ("nan rate", '{"type": "step", "run_id": 1, "index": 0, "commanded_rate_dps": NaN, '
     f'"samples": {json.dumps(SAMPLES)}}}', "NaN is not a number JSON allows"),
    ("infinity in a header", '{"type": "run_started", "run_id": "{run_id}", "header": '
     '{"radius_m": -Infinity}}', "-Infinity is not a number JSON allows"),
    ("float overflow", '{"type": "status", "state": "idle", "table_rate_dps": 1e400}',
     "overflows a 64-bit float"),
    ("short base64", json.dumps({"type": "step", "run_id": 1, "index": 0,
                                 "commanded_rate_dps": 0,
                                 "samples": {**SAMPLES, "n_samples": 5}}), "bytes decoded"),
    ("oversized", json.dumps({"type": "error", "message": "x" * (MAX_MESSAGE_BYTES + 1)}),
     "exceeds the limit"),
    ("long text", json.dumps({"type": "error", "message": "x" * 5000}), "message"),
    ("second hello", json.dumps({"type": "hello", "protocol_version": 1, "token": "t"}),
     "only the first message"),
    ("huge integer", '{"type": "status", "state": "idle", "step_index": ' + "9" * 5000 + "}",
     "an integer of 5000 digits is beyond 64 bits"),
    ("integer beyond int64", '{"type": "run_finished", "run_id": "{run_id}", "outcome": '
     '"aborted", "steps_total": 0, "header": {"packets": {"accepted": 9223372036854775808}}}',
     "beyond 64 bits"),
    ("deep nesting", '{"type": "run_started", "run_id": 1, "header": '
     + "[" * 100_000 + "]" * 100_000 + "}", "nested deeper than 32 levels"),
    ("nesting under the recursion limit", '{"type": "run_started", "run_id": 1, "header": '
     '{"a": ' + "[" * 900 + "]" * 900 + "}}", "nested deeper than 32 levels"),
    ("another station's run", json.dumps({"type": "run_finished", "run_id": 99999,
                                          "outcome": "completed", "steps_total": 0}),
     "no run with id 99999"),
    ("header without channels", json.dumps({"type": "run_started", "run_id": "{run_id}",
                                            "header": {"stimulus": "rate"}}), "channels"),
]


@pytest.mark.parametrize("case, frame, expected", BAD_FRAMES)
def test_bad_message_is_refused_and_the_link_goes_on(live_server, station, session_factory,
                                                     case, frame, expected):
    token, run_id = station
    with _open(live_server, token) as ws:
        assert _reply(ws)["type"] == "welcome"
        ws.send(frame.replace('"{run_id}"', str(run_id)) if isinstance(frame, str) else frame)
        reply = _reply(ws)
        assert reply["type"] == "error" and expected in reply["message"], reply
        assert _still_acknowledges(ws, run_id) == []
    assert _stored_steps(session_factory) == 0


HELLO = {"type": "hello", "protocol_version": PROTOCOL_VERSION, "token": "{token}"}


@pytest.mark.parametrize("first, close_code, reason", [
    ({**HELLO, "protocol_version": PROTOCOL_VERSION + 1}, CLOSE_BAD_VERSION,
     "protocol version 2"),
    ({**HELLO, "token": "not-a-station-token"}, CLOSE_BAD_TOKEN,
     "unknown or revoked station token"),
    ({"type": "status", "state": "idle"}, CLOSE_BAD_HELLO, "expected a hello first"),
    ({**HELLO, "protocol_version": "one"}, CLOSE_BAD_HELLO, "protocol_version"),
])
def test_bad_hello_is_closed_with_a_reason_and_a_reconnect_works(live_server, station, first,
                                                                  close_code, reason):
    token, run_id = station
    ws = connect(live_server.replace("http", "ws") + "/agent/ws")
    ws.send(json.dumps(first).replace("{token}", token))
    assert reason in _reply(ws)["message"]
    with pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=RECEIVE_TIMEOUT_S)
    assert closed.value.rcvd.code == close_code and closed.value.rcvd.reason
    with _open(live_server, token) as again:
        assert _reply(again)["type"] == "welcome"
        _still_acknowledges(again, run_id)


json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() |
                           st.text(max_size=20),
                           lambda inner: st.lists(inner, max_size=4) |
                           st.dictionaries(st.text(max_size=10), inner, max_size=4),
                           max_leaves=12)
agent_messages = st.fixed_dictionaries(
    {"type": st.sampled_from(["status", "run_started", "step", "run_finished", "error",
                              "hello", "ack", "welcome"])},
    optional={"run_id": st.integers(-2, 2**40) | json_values, "index": json_values,
              "header": json_values, "samples": json_values, "outcome": json_values,
              "commanded_rate_dps": json_values, "state": json_values, "steps_total":
              json_values, "message": json_values})


@settings(max_examples=60, derandomize=True, database=None, deadline=None,
          suppress_health_check=list(HealthCheck))
@given(message=agent_messages)
def _fuzz_one(ws, run_id, message):
    ws.send(json.dumps(message))
    # Whatever the message got (an error, an ack, or nothing for a valid status), the link
    # still acknowledges a valid message after it.
    assert all(reply["type"] in ("error", "ack") for reply in _still_acknowledges(ws, run_id))


def test_generated_messages_never_break_the_link(live_server, station, session_factory):
    token, run_id = station
    with _open(live_server, token) as ws:
        assert _reply(ws)["type"] == "welcome"
        _fuzz_one(ws, run_id)
    assert _stored_steps(session_factory) == 0
    with session_factory() as session:
        assert session.get(Run, run_id).status == "running"
