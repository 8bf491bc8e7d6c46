"""The server's Prometheus metrics, one registry per app (GET /metrics, app/routes/metrics.py).

- wimucal_steps_ingested_total: steps stored (a resend of a stored step is not counted);
- wimucal_step_ack_seconds: a step frame's arrival to its ack (sent after its commit);
- wimucal_runs_finished_total{outcome}: runs closed by their station's run_finished;
- wimucal_stations_connected, wimucal_live_subscribers: read when scraped.
Per process: with replicas, Prometheus scrapes each and sums.
"""
from __future__ import annotations

from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

# Ack latency buckets around the goal (p95 < 250 ms at 20 stations).
ACK_BUCKETS_S = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


class ServerMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.steps_ingested = Counter("wimucal_steps_ingested", "Steps stored.",
                                      registry=self.registry)
        self.step_ack_seconds = Histogram("wimucal_step_ack_seconds",
                                          "A step frame's arrival to its ack (after commit).",
                                          buckets=ACK_BUCKETS_S, registry=self.registry)
        self.runs_finished = Counter("wimucal_runs_finished", "Runs closed by their station, "
                                     "by outcome.", ["outcome"], registry=self.registry)
        self.stations_connected = Gauge("wimucal_stations_connected",
                                        "Stations with an agent connected to this process.",
                                        registry=self.registry)
        self.live_subscribers = Gauge("wimucal_live_subscribers",
                                      "Live-feed watchers (page streams) on this process.",
                                      registry=self.registry)

    def observe(self, stations_connected: Callable[[], int],
                live_subscribers: Callable[[], int]) -> None:
        """Read the two gauges from the hub whenever scraped."""
        self.stations_connected.set_function(lambda: float(stations_connected()))
        self.live_subscribers.set_function(lambda: float(live_subscribers()))

    def exposition(self) -> bytes:
        return generate_latest(self.registry)
