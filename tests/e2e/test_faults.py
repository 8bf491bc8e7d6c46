"""Faults injected into real processes on loopback: `wimucal serve`, `simulate`, `agent`.

Issue 6 item 5. Each test starts a quick-profile run through the REST API, injects one fault
mid-run, and then checks what the issue asks of every fault:
- the steps the agent captured (its run directory: run.json and the step CSVs) are the steps
  the server stored (the API), index by index and sample count by sample count, none twice;
- the run's status and reason are right (completed after link and storage faults, aborted
  "e-stop", error naming the device after an unplug or a garbled controller);
- the turntable was commanded to stop when the run could not go on (the simulator's control
  `status` reports a table rate of 0 that stays 0);
- the agent's spool ends empty: every message acknowledged.
The server killed and restarted mid-run is tests/e2e/test_end_to_end.py's.
"""
from __future__ import annotations

import contextlib
import itertools
import json
import os
import sqlite3
import subprocess
import time
from pathlib import Path

import numpy as np
import psycopg
import pytest

from agent.sim.station import send_control
from app.contracts.profiles import get_profile
from app.contracts.protocol import (
    PROTOCOL_VERSION,
    Ack,
    Hello,
    RunStarted,
    Samples,
    StepMessage,
    parse_server_message,
)
from app.services import profiles, runs, stations
from tests.e2e.conftest import (
    START_TIMEOUT_S,
    AgentProcess,
    ServerProcess,
    SimulatorProcess,
    api_client,
    create_station,
)
from tests.e2e.faults import LinkProxy, run_dir_steps, stored_steps
from tests.fixtures.run_data import quick_header
from tests.processes import wait_until

RUN_TIMEOUT_S = 120.0
QUICK_STEPS = len(get_profile("quick").steps())
# Simulated seconds per wall second: high, to keep the file's wall time modest, yet low enough
# that two shared cores keep up with the simulator's clock.
TIME_SCALE = 8.0
# A quick-profile step frame is ~20 kB (docs/agent-protocol.md): a connection is cut part way
# through its second step, so every cut lands mid-frame and progress is still possible.
CUT_AFTER_UPSTREAM_BYTES = 30_000
# ... as long as the steps reach the spool one by one: the agent sends its spool back to back
# on each connection, so two steps queued by a starved agent are cut before any ack can come
# back, on every connection (two clean-clone runs timed out so). The cut test's station runs
# slower, so a stall of the agent queues fewer steps.
CUT_TEST_TIME_SCALE = 4.0
# Simulated seconds the table must keep a rate of 0 to count as stopped, not passing zero.
STOPPED_FOR_SIM_S = 2.0
# The SQLite database's disk for the disk-full fault: room for the schema and a run, then filled.
SMALL_DISK_BYTES = 32 * 1024 * 1024
POLL_S = 0.05
# A cut after a step and a mid-frame cut may fall on one connection: at least half the steps'
# worth of connections are cut.
MIN_CUTS = QUICK_STEPS // 2


@pytest.fixture(scope="module")
def server(module_database_url, tmp_path_factory):
    """One `wimucal serve` per database for the module's tests (a server start costs ~2 CPU-s):
    each test has a station of its own on it (`stack`), and every check reads that station's
    run only."""
    process = ServerProcess(module_database_url, tmp_path_factory.mktemp("server")).start()
    yield process
    process.kill()


_station_numbers = itertools.count(1)


@pytest.fixture
def stack(tmp_path):
    """Factory: stack(server, via=None) -> (token, simulator, agent), a new station (its name
    is agent.station_name), the agent dialling `via` (a LinkProxy) or the server itself, and
    the station online."""
    started = []

    def make(server: ServerProcess, *, seed: int = 1, via: LinkProxy | None = None,
             time_scale: float = TIME_SCALE):
        name = f"lab-{next(_station_numbers)}"
        token = create_station(server.database_url, name)
        simulator = SimulatorProcess(tmp_path, seed=seed, time_scale=time_scale)
        started.append(simulator)
        agent = AgentProcess(via.url if via else server.url, token, simulator.ports,
                             tmp_path / f"agent-{name}", name)
        started.append(agent)
        _wait_online(server, name, agent)
        return token, simulator, agent

    yield make
    for process in reversed(started):
        process.stop()


def _wait_online(server: ServerProcess, name: str, agent: AgentProcess) -> None:
    with api_client(server, "operator") as api:
        wait_until(lambda: any(s["name"] == name and s["online"]
                               for s in api.get("/api/v1/stations").json()),
                   START_TIMEOUT_S, f"station {name} online ({agent.log})")


def _start_run(api, agent: AgentProcess) -> int:
    created = api.post("/api/v1/runs", json={"station": agent.station_name,
                                             "device_serial": "WIMU-FAULT",
                                             "profile": "quick", "orientation": "+z"})
    assert created.status_code == 201, created.text
    return created.json()["id"]


def _run(api, run_id: int) -> dict:
    response = api.get(f"/api/v1/runs/{run_id}")
    assert response.status_code == 200, response.text
    return response.json()


def _finished(api, run_id: int) -> dict | None:
    run = _run(api, run_id)
    return run if run["status"] in ("completed", "aborted", "error") else None


def _wait_finished(api, run_id: int, agent: AgentProcess) -> dict:
    return wait_until(lambda: _finished(api, run_id), RUN_TIMEOUT_S,
                      f"run {run_id} to finish ({agent.log})")


def _wait_steps_stored(api, run_id: int, count: int) -> None:
    wait_until(lambda: len(_run(api, run_id)["steps"]) >= count, RUN_TIMEOUT_S,
               f"{count} step(s) of run {run_id} stored")


def _run_dir(agent: AgentProcess, run_id: int) -> Path:
    return agent.data_dir / "runs" / f"run-{run_id}"


def _assert_all_landed(api, run_id: int, agent: AgentProcess) -> dict:
    """Steps captured with samples = steps stored (an empty step is never sent), none twice,
    nothing left to send; the final run."""
    wait_until(lambda: agent.spool_files() == [], 60, f"the spool of {agent.data_dir} to empty")
    run = _run(api, run_id)
    captured = [(i, n) for i, n in run_dir_steps(_run_dir(agent, run_id)) if n > 0]
    assert stored_steps(run) == captured, (run["steps"], captured)
    assert len({index for index, _ in captured}) == len(captured)
    return run


def _table_stopped(simulator: SimulatorProcess) -> bool:
    """The table's rate is 0 now and still 0 STOPPED_FOR_SIM_S simulated seconds later."""
    first = send_control(simulator.ports["control"], "status")
    if first["table_rate_dps"] != 0.0:
        return False
    wait_until(lambda: send_control(simulator.ports["control"], "status")["sim_time_s"]
               >= first["sim_time_s"] + STOPPED_FOR_SIM_S, 30, "simulated time to pass")
    return send_control(simulator.ports["control"], "status")["table_rate_dps"] == 0.0


def _assert_table_stopped(simulator: SimulatorProcess) -> None:
    wait_until(lambda: _table_stopped(simulator), 30, "the turntable to stop")


def _control(simulator: SimulatorProcess, line: str) -> None:
    reply = send_control(simulator.ports["control"], line)
    assert reply["ok"], reply


# -- link faults ------------------------------------------------------------------------------

def test_a_websocket_dropped_after_every_step_and_mid_frame_loses_and_duplicates_nothing(
        server, stack):
    proxy = LinkProxy(server.port, cut_after_upstream_bytes=CUT_AFTER_UPSTREAM_BYTES)
    try:
        _, simulator, agent = stack(server, via=proxy, time_scale=CUT_TEST_TIME_SCALE)
        with api_client(server, "operator") as api:
            run_id = _start_run(api, agent)
            stored_count = 0
            # Besides the mid-frame cuts, every newly stored step drops the link at once.
            while _finished(api, run_id) is None:
                count = len(_run(api, run_id)["steps"])
                if count > stored_count:
                    stored_count = count
                    proxy.cut()
                time.sleep(POLL_S)
            run = _assert_all_landed(api, run_id, agent)
        assert (run["status"], run["reason"]) == ("completed", None), run
        assert [index for index, _ in stored_steps(run)] == list(range(QUICK_STEPS))
        # Far more connections than one: the link really was dropped over and over.
        assert proxy.cuts >= MIN_CUTS and proxy.connections_accepted > MIN_CUTS
        _assert_table_stopped(simulator)
    finally:
        proxy.close()


def _capture_ended(agent: AgentProcess, run_id: int) -> bool:
    """The agent's run.json records an outcome: the capture is over (online or not)."""
    header = _run_dir(agent, run_id) / "run.json"
    return header.exists() and json.loads(header.read_text(encoding="utf-8"))["outcome"]


def test_an_agent_killed_during_an_outage_resends_its_spool_when_restarted(server, stack):
    proxy = LinkProxy(server.port)
    try:
        token, simulator, agent = stack(server, via=proxy)
        with api_client(server, "operator") as api:
            run_id = _start_run(api, agent)
            _wait_steps_stored(api, run_id, 1)
            proxy.down = True
            proxy.cut()
            # The capture goes on offline; what the server has not acked waits in the spool.
            wait_until(lambda: _capture_ended(agent, run_id), RUN_TIMEOUT_S,
                       f"the capture to end offline ({agent.log})")
            held = agent.spool_files()
            assert len(held) >= 2  # at least the steps after the outage and the end
            agent.process.kill()  # the lab PC crashes with its spool on disk
            agent.process.wait(10)
            assert agent.spool_files() == held
            restarted = AgentProcess(proxy.url, token, simulator.ports, agent.data_dir,
                                     agent.station_name)
            try:
                proxy.down = False
                run = _wait_finished(api, run_id, restarted)
                run = _assert_all_landed(api, run_id, restarted)
            finally:
                restarted.stop()
        assert (run["status"], run["reason"]) == ("completed", None), run
        assert [index for index, _ in stored_steps(run)] == list(range(QUICK_STEPS))
    finally:
        proxy.close()


def test_an_agent_killed_mid_capture_stops_the_table_and_ends_the_run_when_restarted(
        server, stack):
    token, simulator, agent = stack(server)
    with api_client(server, "operator") as api:
        run_id = _start_run(api, agent)
        _wait_steps_stored(api, run_id, 1)
        agent.process.kill()  # the lab PC crashes mid-capture; the table runs on
        agent.process.wait(10)
        assert _capture_ended(agent, run_id) is None
        wait_until(lambda: send_control(simulator.ports["control"], "status")["table_rate_dps"],
                   30, "the table to turn on without its agent")
        restarted = AgentProcess(server.url, token, simulator.ports, agent.data_dir,
                                 agent.station_name)
        try:
            run = _wait_finished(api, run_id, restarted)
            run = _assert_all_landed(api, run_id, restarted)
            _assert_table_stopped(simulator)
            # Restarted once more: the run is reported, so nothing is sent about it again.
            restarted.stop()
            restarted = AgentProcess(server.url, token, simulator.ports, agent.data_dir,
                                     agent.station_name)
            _wait_online(server, agent.station_name, restarted)  # recovery runs before the link
            assert restarted.spool_files() == []
            assert restarted.log.read_text(errors="replace").count(
                f"run {run_id} was left unreported") == 1
        finally:
            restarted.stop()
    assert (run["status"], run["reason"]) == (
        "error", "agent restarted mid-run; the table was stopped"), run
    assert 1 <= len(run["steps"]) < QUICK_STEPS
    assert _capture_ended(agent, run_id) == "error"


# -- device faults ----------------------------------------------------------------------------

@pytest.mark.parametrize("fault, status, reason_has", [
    ("unplug base_station", "error", "base station unplugged"),
    ("estop on", "aborted", "e-stop"),
    ("garble on", "error", "garbled"),
])
def test_a_device_fault_mid_run_ends_the_run_with_its_reason_and_stops_the_table(
        server, stack, fault, status, reason_has):
    _, simulator, agent = stack(server)
    with api_client(server, "operator") as api:
        run_id = _start_run(api, agent)
        _wait_steps_stored(api, run_id, 1)
        _control(simulator, fault)
        run = _wait_finished(api, run_id, agent)
        assert run["status"] == status, run
        assert reason_has in (run["reason"] or ""), run
        run = _assert_all_landed(api, run_id, agent)
        assert 1 <= len(run["steps"]) < QUICK_STEPS
    _assert_table_stopped(simulator)


# -- storage faults ---------------------------------------------------------------------------

@contextlib.contextmanager
def _steps_table_locked(database_url: str):
    """Another session holds the steps table so no step can be written, until the block ends.

    SQLite: BEGIN EXCLUSIVE on another connection (WAL readers still read). PostgreSQL:
    LOCK TABLE steps IN ACCESS EXCLUSIVE MODE (readers of steps wait too)."""
    if database_url.startswith("sqlite"):
        connection = sqlite3.connect(database_url.split("///", 1)[1], isolation_level=None)
        connection.execute("BEGIN EXCLUSIVE")
        try:
            yield
        finally:
            connection.execute("ROLLBACK")
            connection.close()
        return
    with psycopg.connect(database_url.replace("postgresql+psycopg://", "postgresql://")) as pg:
        pg.execute("LOCK TABLE steps IN ACCESS EXCLUSIVE MODE")
        try:
            yield
        finally:
            pg.rollback()


def test_a_locked_database_delays_acks_and_everything_lands_when_it_is_released(server, stack):
    _, simulator, agent = stack(server)
    with api_client(server, "operator") as api:
        run_id = _start_run(api, agent)
        _wait_steps_stored(api, run_id, 1)
        with _steps_table_locked(server.database_url):
            # The capture goes on; no step is acked while the lock holds, so they pile up.
            wait_until(lambda: len(agent.spool_files()) >= 2, RUN_TIMEOUT_S,
                       "two steps held unacknowledged in the spool")
        run = _wait_finished(api, run_id, agent)
        run = _assert_all_landed(api, run_id, agent)
    assert (run["status"], run["reason"]) == ("completed", None), run
    assert [index for index, _ in stored_steps(run)] == list(range(QUICK_STEPS))
    _assert_table_stopped(simulator)


@pytest.fixture
def small_disk(tmp_path):
    """A freshly mounted SMALL_DISK_BYTES tmpfs (needs root), unmounted afterwards."""
    mount_point = tmp_path / "small-disk"
    mount_point.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={SMALL_DISK_BYTES}",
                              "tmpfs", str(mount_point)], capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs for the disk-full fault (needs root): "
                    f"{mounted.stderr.strip()}")
    yield mount_point
    subprocess.run(["umount", "--lazy", str(mount_point)], check=True)


def _fill_disk(path: Path) -> None:
    """Write `path` until the disk refuses (ENOSPC): big blocks, then down to single bytes."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT)
    try:
        for block_bytes in (1 << 20, 1 << 12, 1):
            with contextlib.suppress(OSError):
                while True:
                    os.write(fd, b"\0" * block_bytes)
    finally:
        os.close(fd)


def test_a_full_disk_refuses_acks_and_everything_lands_once_there_is_room(small_disk, stack,
                                                                          tmp_path):
    # SQLite only: PostgreSQL's data directory is the system cluster's, not a disk to fill.
    server = ServerProcess(f"sqlite:///{small_disk / 'wimucal.db'}", tmp_path / "server")
    server.start()
    try:
        _, simulator, agent = stack(server)
        with api_client(server, "operator") as api:
            run_id = _start_run(api, agent)
            _wait_steps_stored(api, run_id, 1)
            filler = small_disk / "filler"
            _fill_disk(filler)
            # The server cannot commit, so it closes with 1011 and acks nothing; the agent
            # reconnects and resends while the capture goes on.
            wait_until(lambda: "code 1011" in agent.log.read_text(errors="replace"),
                       RUN_TIMEOUT_S, "the server to refuse a step for want of disk")
            wait_until(lambda: len(agent.spool_files()) >= 2, RUN_TIMEOUT_S,
                       "two steps held unacknowledged in the spool")
            filler.unlink()
            run = _wait_finished(api, run_id, agent)
            run = _assert_all_landed(api, run_id, agent)
        assert (run["status"], run["reason"]) == ("completed", None), run
        assert [index for index, _ in stored_steps(run)] == list(range(QUICK_STEPS))
        _assert_table_stopped(simulator)
    finally:
        server.kill()


def test_a_step_with_no_accepted_samples_is_acked_or_refused_never_a_storage_failure(app,
                                                                                     client):
    # Seen under load: the capture wrote a step with 0 accepted samples (run.json
    # "samples": 0) and the link then could not get past it.
    with app.state.session_factory() as session:
        _, token = stations.create_station(session, "lab-1")
        profiles.sync_profiles(session)
        run_id = runs.create_run(session, station_name="lab-1", device_serial="WIMU-EMPTY",
                                 profile_name="quick", orientation="+z", radius_m=None,
                                 operator="tester").id
        session.commit()
    empty = Samples.from_arrays(np.zeros(0), np.zeros(0), np.zeros((0, 13), dtype=np.int16))
    with client.websocket_connect("/agent/ws") as ws:
        ws.send_text(Hello(protocol_version=PROTOCOL_VERSION, token=token).to_json())
        ws.receive_text()  # the welcome
        ws.send_text(RunStarted(run_id=run_id, header=quick_header("WIMU-EMPTY")).to_json())
        assert parse_server_message(ws.receive_text()) == Ack(run_id=run_id, index="started")
        ws.send_text(StepMessage(run_id=run_id, index=0, commanded_rate_dps=0.0,
                                 samples=empty).to_json())
        # Refused for good (issue 15: no zero-sample step is stored), named, and the link
        # goes on: our agent never sends one, another agent sets it aside.
        error = parse_server_message(ws.receive_text())
        assert (error.type, error.code, error.retryable, error.run_id, error.index) == (
            "error", "bad_step", False, run_id, 0)
        ws.send_text(StepMessage(run_id=run_id, index=1, commanded_rate_dps=0.0,
                                 samples=Samples.from_arrays(
                                     np.arange(3.0), np.zeros(3),
                                     np.zeros((3, 13), dtype=np.int16))).to_json())
        assert parse_server_message(ws.receive_text()) == Ack(run_id=run_id, index=1)
    with app.state.session_factory() as session:
        assert [s.index for s in runs.get_run(session, run_id).steps] == [1]
