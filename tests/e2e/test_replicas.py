"""Two `wimucal serve` replicas on one PostgreSQL behind a round-robin balancer (no sticky
sessions): a run started through the replica the station is not connected to reaches it; a
live page on that replica sees every step; the replica holding the station is SIGKILLed
mid-run, the agent reconnects through the balancer to the other, and no step is lost."""
from __future__ import annotations

import re
import threading

import httpx
import pytest

from app.contracts.profiles import get_profile
from tests.balancer import RoundRobinBalancer
from tests.e2e.conftest import (
    START_TIMEOUT_S,
    AgentProcess,
    ServerProcess,
    SimulatorProcess,
    api_client,
    create_station,
)
from tests.processes import wait_until

STATION = "lab-1"
METRICS_TOKEN = "replica-test-scraper"
QUICK_STEPS = len(get_profile("quick").steps())
RUN_TIMEOUT_S = 180.0


def _holds_station(server: ServerProcess) -> bool:
    metrics = httpx.get(server.url + "/metrics", timeout=10,
                        headers={"Authorization": f"Bearer {METRICS_TOKEN}"})
    return re.search(r"^wimucal_stations_connected 1\.0$", metrics.text, re.MULTILINE) is not None


class TraceWatcher:
    """A logged-in live page's stream of one run on one replica: the step indices of the
    `trace` events it was sent, until the run's `final`."""

    def __init__(self, client: httpx.Client, run_id: int) -> None:
        self.client, self.run_id = client, run_id
        self.steps: set[int] = set()
        self.final = threading.Event()
        self.thread = threading.Thread(target=self._watch, daemon=True)
        self.thread.start()

    def _watch(self) -> None:
        while not self.final.is_set():  # a stream ends every minute; the page reconnects
            last = max(self.steps, default=-1)
            with self.client.stream("GET", f"/live/runs/{self.run_id}", timeout=None,
                                    headers={"Last-Event-ID": str(last)}) as response:
                event = None
                for line in response.iter_lines():
                    if line.startswith("event: "):
                        event = line.removeprefix("event: ")
                        if event == "final":
                            self.final.set()
                            return
                    elif line.startswith("id: ") and event == "trace":
                        self.steps.add(int(line.removeprefix("id: ")))


@pytest.mark.parametrize("database_url", ["postgresql"], indirect=True)
def test_two_replicas_one_killed_mid_run_lose_no_step(database_url, tmp_path, monkeypatch):
    monkeypatch.setenv("WIMUCAL_METRICS_TOKEN", METRICS_TOKEN)
    replicas = [ServerProcess(database_url, tmp_path / "a").start()]
    replicas.append(ServerProcess(database_url, tmp_path / "b").start())  # a migrated it
    balancer = RoundRobinBalancer([r.port for r in replicas])
    token = create_station(database_url, STATION)
    simulator = SimulatorProcess(tmp_path, seed=3, time_scale=4.0)
    agent = AgentProcess(balancer.url, token, simulator.ports, tmp_path / "agent", STATION)
    try:
        holder = wait_until(lambda: next((r for r in replicas if _holds_station(r)), None),
                            START_TIMEOUT_S, "the station connected to a replica")
        other = replicas[1 - replicas.index(holder)]
        with api_client(other, "operator") as operator:
            wait_until(lambda: any(s["name"] == STATION and s["online"]
                                   for s in operator.get("/api/v1/stations").json()),
                       START_TIMEOUT_S, "the other replica to see the station online")
            created = operator.post("/api/v1/runs", json={
                "station": STATION, "device_serial": "WIMU-0077", "profile": "quick",
                "orientation": "+z"})
            assert created.status_code == 201, created.text
            run_id = created.json()["id"]
            watcher = TraceWatcher(operator, run_id)
            wait_until(lambda: len(operator.get(f"/api/v1/runs/{run_id}").json()["steps"]) >= 2,
                       RUN_TIMEOUT_S, "two steps stored")
            holder.kill()
            run = wait_until(lambda: (r := operator.get(f"/api/v1/runs/{run_id}").json())
                             ["status"] in ("completed", "aborted", "error") and r,
                             RUN_TIMEOUT_S, f"the run to finish ({agent.log})")
            assert run["status"] == "completed", run
            assert sorted(s["index"] for s in run["steps"]) == list(range(QUICK_STEPS))
            assert watcher.final.wait(60), "the live page on the other replica saw no final"
            assert watcher.steps == set(range(QUICK_STEPS))
            assert _holds_station(other)  # the agent came back through the balancer
    finally:
        agent.stop()
        simulator.stop()
        balancer.close()
        for replica in replicas:
            replica.kill()
