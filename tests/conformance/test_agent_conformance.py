"""Agent conformance: any agent implementation, pointed at a scripted server, must follow
docs/agent-protocol.md — store first and resend, in spool order, everything unacknowledged; set
aside what is refused for good and keep what is refused for now; send nothing twice once acked.

    .venv/bin/python -m pytest tests/conformance                      # our agent, simulated rig
    .venv/bin/python -m pytest tests/conformance \\
        --agent-command "my-agent --server {url} --data-dir {data_dir}"

The agent under test gets its station token in WIMUCAL_STATION_TOKEN and must be able to run
the `quick` profile (8 steps) on device CONF-0001 mounted "+z" — on a real or simulated rig.
"""
from __future__ import annotations

import os
import shlex
import subprocess

import pytest

from app.contracts.header import check_against_run, parse_header
from app.contracts.protocol import PROTOCOL_VERSION, RunFinished, RunStarted, Start, StepMessage
from tests.conformance.server import ScriptedServer
from tests.e2e.conftest import AgentProcess, SimulatorProcess
from tests.processes import stop_process

RUN_ID = 41
SERIAL = "CONF-0001"
PLANNED_STEPS = 8
RUN_TIMEOUT_S = 180.0
RECONNECT_TIMEOUT_S = 30.0
TOKEN = "conformance-token"
REFUSED_FOR_GOOD, REFUSED_FOR_NOW = 2, 3  # step indices


@pytest.fixture
def scripted():
    server = ScriptedServer()
    server.start = Start(run_id=RUN_ID, profile="quick", device_serial=SERIAL,
                         orientation="+z", operator="conformance")
    yield server
    server.stop()


@pytest.fixture
def agent_under_test(request, scripted, tmp_path):
    command = request.config.getoption("--agent-command")
    data_dir = tmp_path / "agent"
    if command:
        data_dir.mkdir()
        process = subprocess.Popen(
            shlex.split(command.format(url=scripted.url, data_dir=data_dir)),
            env={**os.environ, "WIMUCAL_STATION_TOKEN": TOKEN},
            stdout=(tmp_path / "agent.log").open("ab"), stderr=subprocess.STDOUT)
        yield
        stop_process(process)
        return
    simulator = SimulatorProcess(tmp_path, seed=3, time_scale=8.0)
    agent = AgentProcess(scripted.url.replace("ws://", "http://").removesuffix("/agent/ws"),
                         TOKEN, simulator.ports, data_dir, scripted.station)
    yield
    agent.stop()
    simulator.stop()


def _keys(messages) -> list[tuple]:
    return [(m.type, getattr(m, "index", None)) for m in messages]


def test_an_agent_resends_in_order_sets_aside_what_is_refused_and_nothing_twice(
        scripted, agent_under_test):
    scripted.refusals = {(RUN_ID, REFUSED_FOR_GOOD): "outside_plan",
                         (RUN_ID, REFUSED_FOR_NOW): "before_start"}
    # 1. The hello, then the whole run with no ack at all.
    scripted.wait_for(lambda: scripted.connections, RECONNECT_TIMEOUT_S, "connect")
    first = scripted.connections[0]
    assert first.hello["type"] == "hello" and first.hello["token"] == TOKEN
    assert type(first.hello["protocol_version"]) is int  # noqa: E721 (a string is no version)
    assert first.hello["protocol_version"] == PROTOCOL_VERSION
    scripted.wait_for(lambda: any(isinstance(m, RunFinished) for m in first.reliable),
                      RUN_TIMEOUT_S, "finish the run")
    assert first.bad == [], first.bad
    sent = first.reliable
    assert isinstance(sent[0], RunStarted) and isinstance(sent[-1], RunFinished), _keys(sent)
    assert all(m.run_id == RUN_ID for m in sent)
    steps = [m.index for m in sent if isinstance(m, StepMessage)]
    assert steps == sorted(set(steps)) and set(steps) <= set(range(PLANNED_STEPS)), steps
    assert REFUSED_FOR_GOOD in steps and REFUSED_FOR_NOW in steps, "too few steps to judge"
    header = parse_header(sent[0].header)
    check_against_run(header, run_id=RUN_ID, device_serial=SERIAL, station=scripted.station,
                      orientation="+z", stimulus="rate", profile="quick",
                      planned_steps=PLANNED_STEPS)

    # 2. A reconnection: everything unacknowledged again, in the same order, except the
    #    message refused for good; the hello says what is held.
    expected = [k for k in _keys(sent) if k != ("step", REFUSED_FOR_GOOD)]
    scripted.refusals = {}
    scripted.acking = True
    scripted.drop()
    scripted.wait_for(lambda: len(scripted.connections) >= 2
                      and len(scripted.connections[1].reliable) >= len(expected),
                      RECONNECT_TIMEOUT_S, "reconnect and resend")
    second = scripted.connections[1]
    [pending] = second.hello["pending"]
    assert (pending["run_id"], pending["started"], pending["finished"]) == (RUN_ID, True, True)
    assert sorted(pending["step_indices"]) == [i for i in steps if i != REFUSED_FOR_GOOD]
    assert _keys(second.reliable) == expected

    # 3. Once acked, nothing comes again.
    scripted.drop()
    scripted.wait_for(lambda: len(scripted.connections) >= 3, RECONNECT_TIMEOUT_S,
                      "reconnect")
    third = scripted.connections[2]
    assert third.hello["pending"] == []
    scripted.drop()  # a fourth connection proves the third had nothing left to send
    scripted.wait_for(lambda: len(scripted.connections) >= 4, RECONNECT_TIMEOUT_S,
                      "reconnect")
    assert third.reliable == []
