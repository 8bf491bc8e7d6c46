"""TLS end to end, real processes: `wimucal serve` terminating HTTPS with a certificate from
a lab CA made in the test, and `wimucal agent` over wss://.

- An agent given the lab CA connects, is welcomed, and completes a run against the simulator.
- An agent that cannot verify the server's certificate (a CA that did not sign it, the
  system's store that does not know the lab CA, a certificate for another host name) exits
  with status 2 and a message saying what to fix, and never talks to the server in clear: a
  relay between them sees TLS handshakes only, and the station never comes online.
"""
from __future__ import annotations

import httpx
import pytest

from tests.e2e.conftest import (
    START_TIMEOUT_S,
    AgentProcess,
    ServerProcess,
    SimulatorProcess,
    api_client,
    create_station,
    wait_until,
)
from tests.e2e.test_end_to_end import QUICK_STEPS, RUN_TIMEOUT_S, _finished
from tests.lab_tls import RecordingRelay, lab_ca_files

# The server's certificate names the address only, so "localhost" is another host name.
SERVER_NAME = "127.0.0.1"


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """The lab CA's files and `wimucal serve` over HTTPS on embedded SQLite."""
    root = tmp_path_factory.mktemp("tls-lab")
    files = lab_ca_files(root / "tls", SERVER_NAME)
    server = ServerProcess(f"sqlite:///{root / 'server' / 'wimucal.db'}", root / "server",
                           tls=files).start()
    yield files, server
    server.kill()


def test_an_agent_with_the_lab_ca_completes_a_run_over_wss(lab, tmp_path):
    files, server = lab
    assert server.url.startswith("https://")
    token = create_station(server.database_url, "lab-tls")
    simulator = SimulatorProcess(tmp_path, seed=6, time_scale=8.0)
    agent = AgentProcess(server.url, token, simulator.ports, tmp_path / "agent", "lab-tls",
                         extra_args=("--ca-file", str(files.ca_file)))
    try:
        with api_client(server, "operator") as api:
            wait_until(lambda: any(s["name"] == "lab-tls" and s["online"]
                                   for s in api.get("/api/v1/stations").json()),
                       START_TIMEOUT_S, f"station lab-tls online over wss ({agent.log})")
            created = api.post("/api/v1/runs", json={
                "station": "lab-tls", "device_serial": simulator.truth()["serial"],
                "profile": "quick", "orientation": "+z"})
            assert created.status_code == 201, created.text
            run_id = created.json()["id"]
            run = wait_until(lambda: _finished(api, run_id), RUN_TIMEOUT_S,
                             f"run {run_id} to finish ({agent.log})")
        assert (run["status"], run["reason"]) == ("completed", None), run
        assert [s["index"] for s in run["steps"]] == list(range(QUICK_STEPS))
        assert run["calibrations"], run
        # The server stored run_finished before the API said so; its ack lands a moment later.
        wait_until(lambda: agent.spool_files() == [], START_TIMEOUT_S, "the spool to empty")
        assert "connected to wss://127.0.0.1" in agent.log.read_text()
    finally:
        assert agent.stop() == 0, agent.log.read_text()[-3000:]
        simulator.stop()
    # A plain-HTTP client is not served on the TLS port.
    with pytest.raises(httpx.HTTPError):
        httpx.get(server.url.replace("https://", "http://") + "/openapi.json", timeout=5)


@pytest.mark.parametrize("case", ["another CA", "system store", "another host name"])
def test_an_agent_refuses_a_server_it_cannot_verify(lab, tmp_path, case):
    files, server = lab
    station = f"lab-refuse-{case.replace(' ', '-')}"
    token = create_station(server.database_url, station)
    relay = RecordingRelay(server.port)
    host, ca_args, expected = {
        "another CA": (SERVER_NAME, ("--ca-file", str(lab_ca_files(tmp_path / "rogue",
                                                                   SERVER_NAME).ca_file)),
                       (f"against the lab CA in {tmp_path / 'rogue' / 'ca.pem'}: "
                        "unable to get local issuer certificate")),
        "system store": (SERVER_NAME, (),
                         ("against the system's certificate store: unable to get local "
                          "issuer certificate")),
        "another host name": ("localhost", ("--ca-file", str(files.ca_file)),
                              "Hostname mismatch, certificate is not valid for 'localhost'"),
    }[case]
    # No run is started: the ports are opened only for a run, so any pyserial URL will do.
    agent = AgentProcess(f"https://{host}:{relay.port}", token,
                         {"turntable": "loop://", "base_station": "loop://"},
                         tmp_path / "agent", station, extra_args=ca_args)
    try:
        status = agent.process.wait(START_TIMEOUT_S)
    finally:
        relay.close()
    output = agent.log.read_text()
    assert status == 2, output
    assert "failed verification" in output and expected in output, output
    assert "never falls back to ws://" in output and "--ca-file" in output, output
    assert relay.first_bytes, "the agent never dialled the server"
    assert all(b.startswith(RecordingRelay.TLS_HANDSHAKE) for b in relay.first_bytes), \
        relay.first_bytes
    with api_client(server, "operator") as api:
        refused = next(s for s in api.get("/api/v1/stations").json() if s["name"] == station)
    assert refused["last_seen_at"] is None and not refused["online"], refused
