"""Load: 20 stations streaming at once plus 50 live-page watchers on one real server.

Issue 6 item 7. One `wimucal serve` process (SQLite by default, or --database-url) on
127.0.0.1. The stations are synthetic agents: 20 asyncio websocket clients speaking the real
protocol (app.contracts.protocol messages over real websockets to /agent/ws), each running its runs
as the server starts them through the REST API, one step every --step-interval-s. Twenty full
simulators with their ptys and capture threads would need more than the two cores this bench
is sized for, and the server's side of the link is the same either way.

Meanwhile 50 logged-in SSE clients watch /live/runs/{id} (and the dashboard stream), and a
prober GETs the live page /runs/{id}/live and the dashboard / as fast as it is answered.

Reported: steps sent, stored and lost (must be 0), step-ack latency (send of a step frame to
its ack, which the server sends after the commit) p50/p95/p99/max, page latency p50/p95/p99
per page, SSE events received, and every 5xx seen.

Run: .venv/bin/python -m bench load [--stations 20] [--watchers 50] [--runs-per-station 3]
     [--step-interval-s 0.3] [--database-url URL]  -> table, bench/results/load.json
"""
from __future__ import annotations

import argparse
import asyncio
import random
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
from websockets.asyncio.client import connect

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.contracts.protocol import (  # noqa: E402
    PROTOCOL_VERSION,
    Ack,
    Hello,
    RunFinished,
    RunStarted,
    Samples,
    ServerError,
    Start,
    Status,
    StepMessage,
    parse_server_message,
)
from bench.common import print_table, write_results  # noqa: E402
from tests.e2e.conftest import ServerProcess, api_client, create_station  # noqa: E402
from tests.fixtures.run_data import QUICK_RATES_DPS, quick_header, quick_step  # noqa: E402

STATUS_INTERVAL_S = 0.15     # the agent's throttled status stream (docs/agent-protocol.md)
RUN_TIMEOUT_S = 300.0


def percentile_ms(values_s: list[float], q: float) -> float:
    return float(np.percentile(values_s, q) * 1000.0) if values_s else float("nan")


class SyntheticAgent:
    """One station: hello, then for every start a run_started, the steps, a run_finished."""

    def __init__(self, url: str, token: str, name: str, step_interval_s: float) -> None:
        self.url, self.token, self.name = url, token, name
        self.step_interval_s = step_interval_s
        self.ack_latencies_s: list[float] = []
        self.steps_sent: dict[int, int] = {}        # run id -> steps sent
        self.finished = asyncio.Event()
        self.runs_wanted = 0
        self._sent_at: dict[tuple[int, object], float] = {}
        self._acked: dict[tuple[int, object], asyncio.Event] = {}

    async def serve(self, runs_wanted: int) -> None:
        self.runs_wanted = runs_wanted
        async with connect(self.url, max_size=None) as ws:
            await ws.send(Hello(protocol_version=PROTOCOL_VERSION, token=self.token,
                                station_name=self.name, software_version="bench").to_json())
            receiver = asyncio.create_task(self._receive(ws))
            await self.finished.wait()
            receiver.cancel()

    async def _receive(self, ws) -> None:
        async for frame in ws:
            message = parse_server_message(frame)
            if isinstance(message, Ack):
                key = (message.run_id, message.index)
                if key in self._sent_at:
                    if isinstance(message.index, int):
                        self.ack_latencies_s.append(time.perf_counter() - self._sent_at[key])
                    self._acked[key].set()
            elif isinstance(message, Start):
                asyncio.create_task(self._run(ws, message.run_id, message.device_serial))
            elif isinstance(message, ServerError):  # say why, ahead of the ack's time-out
                print(f"station {self.name}: {message.code}: {message.message}", file=sys.stderr)

    async def _reliable(self, ws, message) -> None:
        """Send and wait for the ack, as the real agent's spool does before forgetting it."""
        index = getattr(message, "index", None)
        key = (message.run_id, index if isinstance(message, StepMessage)
               else "started" if isinstance(message, RunStarted) else "finished")
        self._acked[key] = asyncio.Event()
        self._sent_at[key] = time.perf_counter()
        await ws.send(message.to_json())
        await asyncio.wait_for(self._acked[key].wait(), RUN_TIMEOUT_S)

    async def _run(self, ws, run_id: int, device_serial: str) -> None:
        header = {**quick_header(device_serial), "station": self.name}
        await self._reliable(ws, RunStarted(run_id=run_id, header=header))
        acks = []
        for index in range(len(QUICK_RATES_DPS)):
            await ws.send(Status(run_id=run_id, state="RUN", step_index=index,
                                 steps_total=len(QUICK_RATES_DPS)).to_json())
            kwargs = quick_step(index, seed=run_id)
            # Steps go out on the capture's schedule, whether or not earlier acks are back.
            acks.append(asyncio.create_task(self._reliable(ws, StepMessage(
                run_id=run_id, index=index, commanded_rate_dps=kwargs["commanded_rate_dps"],
                samples=Samples.from_arrays(kwargs["t_s"], kwargs["table_rate_dps"],
                                            kwargs["codes"])))))
            self.steps_sent[run_id] = index + 1
            await asyncio.sleep(self.step_interval_s)
        await asyncio.gather(*acks)
        await self._reliable(ws, RunFinished(run_id=run_id, outcome="completed",
                                             steps_total=len(QUICK_RATES_DPS)))
        if len(self.steps_sent) >= self.runs_wanted:
            self.finished.set()


class Watcher:
    """A logged-in browser's EventSource on one live stream: counts events, notes 5xx.

    Like the live page (sse-close="final"), it stops watching a run at its final event, and
    then follows the dashboard's stream; any other end of a stream is reconnected."""

    def __init__(self, client: httpx.AsyncClient, path: str) -> None:
        self.client, self.path = client, path
        self.events = 0
        self.statuses: list[int] = []

    async def watch(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            async with self.client.stream("GET", self.path, timeout=None) as response:
                self.statuses.append(response.status_code)
                if response.status_code != 200:
                    return
                async for line in response.aiter_lines():
                    self.events += line.startswith("event:")
                    if line == "event: final":
                        self.path = "/live/dashboard"
                        break
                    if stop.is_set():
                        return


async def probe(client: httpx.AsyncClient, paths: list[tuple[str, str]], stop: asyncio.Event,
                latencies_s: dict[str, list[float]], statuses: list[int]) -> None:
    while not stop.is_set():
        for label, path in paths:
            began_s = time.perf_counter()
            response = await client.get(path)
            latencies_s[label].append(time.perf_counter() - began_s)
            statuses.append(response.status_code)


def async_client_like(client: httpx.Client) -> httpx.AsyncClient:
    """An async client with the logged-in sync client's cookie and CSRF header."""
    return httpx.AsyncClient(base_url=str(client.base_url), cookies=client.cookies,
                             headers=dict(client.headers), timeout=60,
                             limits=httpx.Limits(max_connections=200))


async def load(server: ServerProcess, args) -> dict:
    names = [f"load-{i:02d}" for i in range(args.stations)]
    agents = [SyntheticAgent(server.url.replace("http", "ws") + "/agent/ws",
                             create_station(server.database_url, name), name,
                             args.step_interval_s) for name in names]
    serving = [asyncio.create_task(a.serve(args.runs_per_station)) for a in agents]
    operator_sync = api_client(server, "operator")
    watcher_sync = api_client(server, "qa")
    operator, viewer = async_client_like(operator_sync), async_client_like(watcher_sync)
    statuses: list[int] = []
    try:
        while sum(s["online"] for s in (await operator.get("/api/v1/stations")).json()
                  if s["name"] in names) < len(names):
            await asyncio.sleep(0.1)
        began_s = time.perf_counter()
        run_ids: list[int] = []
        stop = asyncio.Event()
        watchers: list[Watcher] = []
        tasks: list[asyncio.Task] = []
        latencies_s: dict[str, list[float]] = {"live page": [], "dashboard": []}
        for round_index in range(args.runs_per_station):
            round_ids = []
            for name in names:
                created = await operator.post("/api/v1/runs", json={
                    "station": name, "device_serial": f"LOAD{random.randrange(10**6):06d}",
                    "profile": "quick", "orientation": "+z"})
                statuses.append(created.status_code)
                created.raise_for_status()
                round_ids.append(created.json()["id"])
            run_ids += round_ids
            if round_index == 0:
                # Watchers spread over the first round's runs and the dashboard stream; a run
                # stream ends with its run, so they then follow the dashboard.
                for i in range(args.watchers):
                    path = (f"/live/runs/{round_ids[i % len(round_ids)]}" if i % 5
                            else "/live/dashboard")
                    watchers.append(Watcher(viewer, path))
                tasks += [asyncio.create_task(w.watch(stop)) for w in watchers]
                tasks.append(asyncio.create_task(probe(
                    viewer, [("live page", f"/runs/{round_ids[0]}/live"), ("dashboard", "/")],
                    stop, latencies_s, statuses)))
            while True:  # the next round starts when every station is idle again
                runs = [(await operator.get(f"/api/v1/runs/{r}")).json() for r in round_ids]
                if all(r["status"] in ("completed", "aborted", "error") for r in runs):
                    break
                await asyncio.sleep(0.25)
        elapsed_s = time.perf_counter() - began_s
        await asyncio.wait_for(asyncio.gather(*serving), RUN_TIMEOUT_S)
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)

        sent = {run_id: n for a in agents for run_id, n in a.steps_sent.items()}
        stored = {}
        for run_id in run_ids:
            run = (await operator.get(f"/api/v1/runs/{run_id}")).json()
            indices = [s["index"] for s in run["steps"]]
            assert len(indices) == len(set(indices)), f"run {run_id} stored a step twice"
            stored[run_id] = (len(indices), run["status"])
    finally:
        await operator.aclose()
        await viewer.aclose()
        operator_sync.close()
        watcher_sync.close()
    ack_s = [x for a in agents for x in a.ack_latencies_s]
    statuses += [s for w in watchers for s in w.statuses]
    return {
        "stations": args.stations, "watchers": args.watchers,
        "runs": len(run_ids), "elapsed_s": elapsed_s,
        "steps_sent": sum(sent.values()),
        "steps_stored": sum(n for n, _ in stored.values()),
        "steps_lost": sum(max(sent.get(r, 0) - n, 0) for r, (n, _) in stored.items()),
        "runs_not_completed": sum(status != "completed" for _, status in stored.values()),
        "ack_latency_ms": {f"p{q}": percentile_ms(ack_s, q) for q in (50, 95, 99)}
        | {"max": max(ack_s) * 1000.0, "n": len(ack_s)},
        "page_latency_ms": {label: {f"p{q}": percentile_ms(values, q) for q in (50, 95, 99)}
                            | {"n": len(values)} for label, values in latencies_s.items()},
        "sse_events_received": sum(w.events for w in watchers),
        "responses_5xx": sum(s >= 500 for s in statuses),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stations", type=int, default=20)
    parser.add_argument("--watchers", type=int, default=50)
    parser.add_argument("--runs-per-station", type=int, default=3)
    parser.add_argument("--step-interval-s", type=float, default=0.3)
    parser.add_argument("--database-url", default=None,
                        help="default: a new SQLite file in a temporary directory")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="wimucal-load-") as tmp:
        database_url = args.database_url or f"sqlite:///{tmp}/wimucal.db"
        server = ServerProcess(database_url, Path(tmp) / "server").start()
        try:
            results = asyncio.run(load(server, args))
        finally:
            server.kill()
    results["database"] = database_url.split(":", 1)[0]
    rows = [{"measure": "step ack", **{k: results["ack_latency_ms"][k]
                                        for k in ("p50", "p95", "p99")},
             "n": results["ack_latency_ms"]["n"]}]
    rows += [{"measure": f"GET {label}", **{k: v[k] for k in ("p50", "p95", "p99")},
              "n": v["n"]} for label, v in results["page_latency_ms"].items()]
    print(f"{results['stations']} stations, {results['watchers']} SSE watchers, "
          f"{results['runs']} runs in {results['elapsed_s']:.1f} s on {results['database']}")
    print_table(rows, ["measure", "p50", "p95", "p99", "n"])
    print(f"steps sent {results['steps_sent']}, stored {results['steps_stored']}, lost "
          f"{results['steps_lost']}; runs not completed {results['runs_not_completed']}; "
          f"SSE events {results['sse_events_received']}; 5xx {results['responses_5xx']}")
    print(f"-> {write_results('load', results)}")
    return 1 if results["steps_lost"] or results["responses_5xx"] \
        or results["runs_not_completed"] else 0


if __name__ == "__main__":
    sys.exit(main())
