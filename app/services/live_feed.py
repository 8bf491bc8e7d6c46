"""The live feed for pages: what the stations' runs are doing, as typed events on the bus.

The agent gateway reports what it stored or was told (`on_status`, `on_stored`,
`on_online`); the feed keeps the recent runs' state (status, steps, final) so a late
watcher gets a snapshot, and publishes each event once on the bus. `subscribe` gives a
watcher the latest snapshot at once, then the deltas, a status at most every
`live_status_interval_s`, and a distinct final event when a run ends.
"""
from __future__ import annotations

import asyncio
import math
import time
from collections import OrderedDict
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

from app.contracts.protocol import RunFinished, RunStarted, Status, StepMessage
from app.services.hub_bus import LocalBus, Topic, topic
from app.services.hub_events import (
    BusEvent,
    HubEvent,
    Overflow,
    RunBegan,
    RunFinal,
    RunSnapshot,
    StationOnline,
    StationSnapshot,
    StationStatus,
    StepStored,
    from_dict,
)

LIVE_STATUS_INTERVAL_S = 0.15   # one station framework's figure: smooth, and cheap to render
RECENT_RUNS_KEPT = 256          # finished runs whose final event a late subscriber still gets


@dataclass
class _RunLive:
    run_id: int
    station: str
    status: dict[str, Any] | None = None
    steps: list[StepStored] = field(default_factory=list)
    final: RunFinal | None = None


def step_event(station: str, message: StepMessage, summary: dict[str, Any]) -> StepStored:
    # From the step as stored: its channels are the run header's, read from the database, so
    # a run this server meets mid-way (after a restart, say) is described like any other.
    return StepStored(run_id=message.run_id, station=station, index=message.index,
                      commanded_rate_dps=message.commanded_rate_dps,
                      n_samples=message.samples.n_samples,
                      table_rate_mean_dps=summary.get("table_rate_mean_dps"),
                      mean_lsb={name: stats.get("mean_lsb")
                                for name, stats in summary.get("channels", {}).items()})


class LiveFeed:
    """The recent runs of one server and their watchers.

    `station_state(name)` gives (online, active_run_id, status) of a station for its
    snapshot."""

    def __init__(self, station_state: Callable[[str], tuple[bool, int | None, Any]], *,
                 live_status_interval_s: float = LIVE_STATUS_INTERVAL_S) -> None:
        self.bus = LocalBus()
        self.live_status_interval_s = live_status_interval_s
        self._station_state = station_state
        # Called with every event this replica originates (app/services/replication.py).
        self.relay: Callable[[BusEvent], None] | None = None
        self._runs: OrderedDict[int, _RunLive] = OrderedDict()
        # Counts the events published to station topics: a page re-rendered on any station
        # event shares a render started since the event that woke it (app/pages/shared_renders).
        self.version = 0

    def run_live(self, run_id: int, station: str) -> _RunLive:
        live = self._runs.get(run_id)
        if live is None:
            live = self._runs[run_id] = _RunLive(run_id, station)
            while len(self._runs) > RECENT_RUNS_KEPT:
                self._runs.popitem(last=False)
        return live

    def _publish_station(self, station: str, event: BusEvent) -> None:
        self.version += 1
        self.bus.publish(("station", station), event)

    def _apply(self, event: BusEvent) -> None:
        """Keep the run's state for late watchers and publish the event to its topics."""
        self._publish_station(event.station, event)
        if isinstance(event, StationOnline):
            return
        if isinstance(event, StationStatus):
            run_id = event.status.get("run_id")
            if run_id is None:
                return
            live = self.run_live(run_id, event.station)
            if live.station != event.station or live.final is not None:
                return
            live.status = event.status
        else:
            live = self.run_live(event.run_id, event.station)
            if isinstance(event, StepStored):
                live.steps.append(event)
            elif isinstance(event, RunFinal):
                live.final = event
        self.bus.publish(("run", live.run_id), event)

    def _emit(self, event: BusEvent) -> None:
        self._apply(event)
        if self.relay is not None:
            self.relay(event)

    def receive(self, data: dict[str, Any]) -> None:
        """An event another replica published (its to_dict form): to this one's watchers."""
        self._apply(from_dict(data))

    def on_online(self, station: str, online: bool) -> None:
        self._emit(StationOnline(station, online))

    def on_status(self, station: str, message: Status) -> dict[str, Any]:
        """Publish a station's status; the status as the snapshot shows it."""
        status = message.model_dump(exclude={"type"})
        self._emit(StationStatus(station, status))
        return status

    def on_stored(self, station: str, message: RunStarted | StepMessage | RunFinished,
                  step_summary: dict[str, Any] | None) -> None:
        event: BusEvent
        if isinstance(message, RunStarted):
            event = RunBegan(message.run_id, station)
        elif isinstance(message, StepMessage):
            event = step_event(station, message, step_summary or {})
        else:
            event = RunFinal(message.run_id, station, message.outcome, message.reason,
                             message.steps_total)
        self._emit(event)

    def _snapshot(self, to: Topic) -> StationSnapshot | RunSnapshot:
        kind, key = to
        if kind == "station":
            online, active_run_id, status = self._station_state(key)
            return StationSnapshot(key, online, active_run_id, status)
        live = self._runs.get(key)
        if live is None:
            return RunSnapshot(key, None, None)
        return RunSnapshot(key, live.station, live.status, tuple(live.steps), live.final)

    async def subscribe(self, *, run_id: int | None = None,
                        station: str | None = None) -> AsyncIterator[HubEvent]:
        """Live events of one run or one station: a snapshot first, then deltas.

        A run's feed ends after its final event (sent at once to a late subscriber of a
        recently finished run); a station's feed goes on. A run this server has not seen
        since it started (older, or before a restart) gets an empty snapshot: read the
        database for it. A watcher too far behind gets Overflow and the end.
        """
        to = topic(run_id, station)
        with self.bus.subscription(to) as subscription:
            snapshot = self._snapshot(to)
            yield snapshot
            if isinstance(snapshot, RunSnapshot) and snapshot.final is not None:
                yield snapshot.final
                return
            last_status_s = -math.inf
            while True:
                await subscription.wait()
                if subscription.overflowed:
                    yield Overflow()
                    return
                if isinstance(subscription.events[0], StationStatus):
                    wait_s = last_status_s + self.live_status_interval_s - time.monotonic()
                    if wait_s > 0:
                        await asyncio.sleep(wait_s)  # a newer status may replace it meanwhile
                    last_status_s = time.monotonic()
                event = subscription.events.popleft()
                yield event
                if to[0] == "run" and isinstance(event, RunFinal):
                    return
