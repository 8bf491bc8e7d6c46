"""A station agent restarted on the data dir a killed one left: its runs are reported once.

A real StationAgent against the hand-written websocket peer of test_link.py; the run directory
and ledger are laid out as a kill would leave them.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from agent.station import RESTART_REASON, StationAgent
from app.contracts.protocol import RunFinished, StepMessage
from app.contracts.rundir import RunDirWriter
from tests.agent.test_link import WAIT_S, Peer, wait_until

HEADER = {"stimulus": "rate", "device_serial": "A", "sample_rate_hz": 100.0,
          "channels": [{"name": "gx", "kind": "gyro", "unit": "lsb"}], "outcome": None}


@pytest.fixture
def peer():
    p = Peer()
    yield p
    p.stop()


def _killed_mid_capture(data_dir, ledger: str = "started\n0\n"):
    """Run 7 capturing: steps 0 and 1 on disk, run_started and step 0 spooled (and acked
    since), as the ledger says."""
    writer = RunDirWriter(data_dir / "runs" / "run-7", HEADER)
    for index in (0, 1):
        writer.write_step(index, 10.0 * index, np.arange(3.0), np.full(3, 10.0 * index),
                          np.full((3, 1), index), samples=3)
    (data_dir / "reported").mkdir(parents=True)
    (data_dir / "reported" / "run-7").write_text(ledger)


def _agent(peer, data_dir) -> StationAgent:
    # No turntable at that path: the stop is attempted, and its failure tolerated.
    return StationAgent(peer.url, "token-1", str(data_dir / "no-such-tty"),
                        str(data_dir / "no-such-tty"), data_dir, station_name="lab-1",
                        backoff_initial_s=0.02, backoff_max_s=0.2)


def test_a_run_left_capturing_is_ended_once_with_its_unspooled_step(peer, tmp_path):
    _killed_mid_capture(tmp_path)
    agent = _agent(peer, tmp_path)
    agent.start()
    try:
        wait_until(lambda: len(agent.link.spool) == 0 and len(peer.received) == 2)
    finally:
        agent.stop()
    step, finished = peer.received
    assert isinstance(step, StepMessage) and (step.run_id, step.index) == (7, 1)
    t_s, _, codes = step.samples.arrays()
    assert t_s.tolist() == [0.0, 1.0, 2.0] and codes.tolist() == [[1], [1], [1]]
    assert step.extra == {"file": "step_001.csv", "samples": 3}
    assert isinstance(finished, RunFinished)
    assert (finished.run_id, finished.outcome, finished.reason, finished.steps_total) == (
        7, "error", RESTART_REASON, 2)
    header = json.loads((tmp_path / "runs" / "run-7" / "run.json").read_text())
    assert (header["outcome"], header["reason"]) == ("error", RESTART_REASON)
    assert finished.header == header

    again = _agent(peer, tmp_path)
    again.start()
    try:
        assert again.link.online.wait(WAIT_S)
    finally:
        again.stop()
    assert len(peer.received) == 2 and len(peer.hellos) == 2 and peer.hellos[1].pending == []


def test_a_run_killed_before_its_run_started_was_spooled_sends_it_first(peer, tmp_path):
    # The server stores no step before its run's run_started (docs/agent-protocol.md).
    _killed_mid_capture(tmp_path, ledger="")
    agent = _agent(peer, tmp_path)
    agent.start()
    try:
        wait_until(lambda: len(agent.link.spool) == 0 and len(peer.received) == 4)
    finally:
        agent.stop()
    assert [(m.type, getattr(m, "index", None)) for m in peer.received] == [
        ("run_started", None), ("step", 0), ("step", 1), ("run_finished", None)]
    assert peer.received[0].header["device_serial"] == "A"


def test_the_agent_makes_its_devices_with_the_factories_it_was_given(peer, tmp_path):
    """No pty: a pyserial loopback stands where a controller would answer, so the stop of the
    interrupted run is attempted through the factory's driver, and its silence tolerated."""
    from agent.devices.microlynx import MicroLynx

    _killed_mid_capture(tmp_path)
    made: list[MicroLynx] = []

    def turntable() -> MicroLynx:
        made.append(MicroLynx("loop://", answer_timeout_s=0.2))
        return made[-1]

    agent = StationAgent(peer.url, "token-1", "unused", "unused", tmp_path,
                         station_name="lab-1", turntable_factory=turntable,
                         backoff_initial_s=0.02, backoff_max_s=0.2)
    agent.start()
    try:
        wait_until(lambda: len(peer.received) == 2)
    finally:
        agent.stop()
    assert len(made) == 1 and made[0].url == "loop://"
