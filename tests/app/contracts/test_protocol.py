"""The wire messages: round trips, the sample encoding, and refusals that say what was wrong."""
from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from app.contracts.protocol import (
    MAX_MESSAGE_BYTES,
    MAX_NESTING_DEPTH,
    MAX_SAMPLES_PER_STEP,
    PROTOCOL_VERSION,
    Ack,
    Hello,
    PendingRun,
    ProtocolError,
    RunFinished,
    RunStarted,
    Samples,
    Start,
    Status,
    StepMessage,
    Welcome,
    ack_subject,
    parse_agent_message,
    parse_server_message,
)


def _samples(n: int = 5, channels: int = 13, big: bool = False) -> tuple:
    t_s = np.arange(n) / 200.0
    rate = np.full(n, 150.0) + np.arange(n) * 1e-4
    codes = (np.arange(n * channels).reshape(n, channels) - 7).astype(np.int64)
    if big:
        codes[0, 0] = 70_000  # beyond int16
    return t_s, rate, codes


@pytest.mark.parametrize("big", [False, True])
def test_step_round_trip_keeps_every_value(big):
    t_s, rate, codes = _samples(big=big)
    step = StepMessage(run_id=3, index=2, commanded_rate_dps=150.0,
                       samples=Samples.from_arrays(t_s, rate, codes), extra={"samples": 5})
    back = parse_agent_message(step.to_json())
    assert back == step
    assert back.samples.codes_dtype == ("<i4" if big else "<i2")
    t2, r2, c2 = back.samples.arrays()
    assert np.array_equal(t2, t_s) and np.array_equal(r2, rate) and np.array_equal(c2, codes)


def test_empty_step_round_trips():
    samples = Samples.from_arrays(np.empty(0), np.empty(0), np.empty((0, 13), dtype=np.int32))
    t_s, rate, codes = samples.arrays()
    assert t_s.shape == (0,) and codes.shape == (0, 13)


@pytest.mark.parametrize("message", [
    Hello(protocol_version=PROTOCOL_VERSION, token="t", station_name="s", active_run_id=4,
          pending=[PendingRun(run_id=4, started=True, step_indices=[0, 1])]),
    Status(run_id=1, state="RUN", table_rate_dps=-300.0, accelerating=True, step_index=1,
           steps_total=6, packets_accepted=10, packets_rejected={"crc": 1}),
    RunStarted(run_id=1, header={"format": "wimucal-run/1", "device_serial": "A1"}),
    RunFinished(run_id=1, outcome="aborted", reason="e-stop pressed", steps_total=2),
])
def test_agent_messages_round_trip(message):
    assert parse_agent_message(message.to_json()) == message


@pytest.mark.parametrize("message", [
    Welcome(station="lab-1"),
    Start(run_id=9, profile="quick", device_serial="WIMU-7", orientation="-z", radius_m=None,
          operator="ann"),
    Ack(run_id=9, index=0), Ack(run_id=9, index="started"), Ack(run_id=9, index="finished"),
])
def test_server_messages_round_trip(message):
    assert parse_server_message(message.to_json()) == message


def test_ack_subject_names_what_the_ack_carries():
    assert ack_subject(RunStarted(run_id=1, header={})) == "started"
    assert ack_subject(RunFinished(run_id=1, outcome="completed", steps_total=0)) == "finished"
    t_s, rate, codes = _samples()
    step = StepMessage(run_id=1, index=4, commanded_rate_dps=0.0,
                       samples=Samples.from_arrays(t_s, rate, codes))
    assert ack_subject(step) == 4


def _step_dict(**samples_changes) -> dict:
    t_s, rate, codes = _samples()
    step = StepMessage(run_id=1, index=0, commanded_rate_dps=0.0,
                       samples=Samples.from_arrays(t_s, rate, codes))
    data = json.loads(step.to_json())
    data["samples"].update(samples_changes)
    return data


@pytest.mark.parametrize("frame, expected", [
    (b"{}", "expected a JSON text frame"),
    ("not json", "not valid JSON"),
    ("[1, 2]", "expected a JSON object with a 'type' field"),
    ('{"type": "launch"}', "does not match any of the expected tags"),
    ('{"type": "hello", "token": "t"}', "protocol_version: Field required"),
    ('{"type": "run_finished", "run_id": 1, "outcome": "maybe", "steps_total": 0}',
     "outcome: Input should be 'completed', 'aborted' or 'error'"),
    ('{"type": "run_started", "run_id": 0, "header": {}}', "run_id: Input should be greater"),
    (json.dumps({**_step_dict(), "surprise": 1}), "surprise: Extra inputs are not permitted"),
    (json.dumps(_step_dict(n_samples=6)), "t_s: 40 bytes decoded; expected 6 values"),
    (json.dumps(_step_dict(codes="!!!")), "codes: expected base64 text"),
    (json.dumps(_step_dict(n_samples=MAX_SAMPLES_PER_STEP + 1)),
     f"less than or equal to {MAX_SAMPLES_PER_STEP}"),
    ('{"type": "status", "state": "idle", "table_rate_dps": NaN}', "NaN is not a number"),
    ('{"type": "run_started", "run_id": 1, "header": {"x": [Infinity]}}',
     "Infinity is not a number"),
    ('{"type": "status", "state": "idle", "elapsed_s": -1e999}', "overflows a 64-bit float"),
    ('{"type": "status", "state": "idle", "step_index": ' + "1" * 5000 + "}",
     "an integer of 5000 digits is beyond 64 bits"),
    ('{"type": "status", "state": "idle", "step_index": -9223372036854775809}',
     "an integer of 19 digits is beyond 64 bits"),
    ('{"type": "run_started", "run_id": 1, "header": ' + "[" * 10**5 + "]" * 10**5 + "}",
     f"nested deeper than {MAX_NESTING_DEPTH} levels"),
    ('{"type": "run_started", "run_id": 1, "header": ' + "{\"a\": " * 40 + "1" + "}" * 41,
     f"nested deeper than {MAX_NESTING_DEPTH} levels"),
])
def test_bad_agent_messages_are_refused_saying_what_was_expected(frame, expected):
    with pytest.raises(ProtocolError) as info:
        parse_agent_message(frame)
    assert expected in str(info.value)


def test_oversized_message_is_refused_before_parsing():
    frame = json.dumps({"type": "run_started", "run_id": 1,
                        "header": {"pad": "x" * MAX_MESSAGE_BYTES}})
    with pytest.raises(ProtocolError, match=f"exceeds the limit of {MAX_MESSAGE_BYTES} bytes"):
        parse_agent_message(frame)


def test_non_finite_samples_are_refused():
    rate = np.zeros(5)
    rate[1] = float("nan")
    data = _step_dict(table_rate_dps=base64.b64encode(rate.astype("<f8").tobytes()).decode())
    with pytest.raises(ProtocolError, match="must be finite"):
        parse_agent_message(json.dumps(data))


def test_codes_beyond_int32_cannot_be_encoded():
    with pytest.raises(ValueError, match="do not fit in int32"):
        Samples.from_arrays(np.zeros(1), np.zeros(1), np.array([[2**40]]))


def test_the_extremes_a_database_column_holds_get_through():
    status = parse_agent_message('{"type": "status", "state": "idle", "step_index": '
                                 '-9223372036854775808, "packets_accepted": 9223372036854775807, '
                                 '"table_rate_dps": 1.7976931348623157e308}')
    assert (status.step_index, status.packets_accepted, status.table_rate_dps) == (
        -2**63, 2**63 - 1, 1.7976931348623157e308)
