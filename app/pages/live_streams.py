"""The live pages' streams, built on the station hub's `subscribe` (SSE framing: app/pages/sse.py).

The server pushes HTML fragments (named SSE events swapped by htmx's SSE extension) and, for
the live charts, small JSON "trace" events that static/js/wimucal.js appends to plotly traces:
- a run's stream: `status` (lights, table rate, progress, packet counts), `steps` (per-step
  mean ± std and the response so far), `trace` (one per stored step: its thinned samples for
  the table-rate and sensor charts, with the step index as event id), and a distinct `final`,
  after which the stream ends.
- the dashboard's and the stations' streams: the dashboard's live part or the station cards,
  re-rendered on any station event, at most every DASHBOARD_MIN_INTERVAL_S.
A page reloaded, or reconnecting after a server restart, is brought up to date from the
database and the hub's latest snapshot. Database work and rendering run in worker threads, and
a fragment that is the same for every watcher is rendered once per event
(app/pages/shared_renders.py), never on the event loop.
"""
from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator, Callable, Hashable
from functools import partial
from typing import Any

import anyio.to_thread
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import Request

from app.models import RUN_FINISHED, Run
from app.pages import dashboard, run_view
from app.pages.shared_renders import SharedRenders
from app.pages.sse import KEEP_ALIVE, KEEPALIVE_S, RETRY, STREAM_MAX_S, Subscriptions, sse
from app.pages.templating import render_fragment
from app.services import NotFound, runs, stations
from app.services.hub_events import (
    RunBegan,
    RunFinal,
    RunSnapshot,
    StationStatus,
    StepStored,
)
from app.services.station_hub import StationHub

DASHBOARD_MIN_INTERVAL_S = 0.5


class _RunStream:
    """Renders one run's fragments; database work runs in a worker thread."""

    def __init__(self, request: Request, hub: StationHub,
                 session_factory: sessionmaker[Session], renders: SharedRenders, run_id: int,
                 next_trace_step: int) -> None:
        self.request, self.hub, self.session_factory = request, hub, session_factory
        self.renders = renders
        self.run_id = run_id
        # The first step whose samples the browser's charts lack: steps before it
        # were drawn by the page, or sent on this stream or an earlier one (Last-Event-ID).
        self.next_trace_step = next_trace_step
        self.run: Run | None = None
        self.channels: list[str] = []
        self.steps_stored = 0

    @property
    def loaded_run(self) -> Run:
        """The run, once `load` has read it."""
        if self.run is None:
            raise RuntimeError("the run's stream was used before load()")
        return self.run

    def _online(self) -> bool:
        return self.loaded_run.station.name in self.hub.online_stations()

    def _read(self) -> tuple[list[str], list[int]]:
        """Read the run from the database: the status and steps fragments as they stand, and
        the indices of its stored steps."""
        with self.session_factory() as session:
            self.run = run = runs.get_run(session, self.run_id)
            _ = run.station, run.device  # loaded now: the fragments use them after the session
            self.channels = run_view.watched_channels(run)
            rows = run_view.step_rows(run_view.stored_steps(session, self.run_id), self.channels)
        self.steps_stored = len(rows)
        status = run_view.live_status(self.hub, run)
        return ([self._status_event(status, self._online()), self._steps_event(rows)],
                [r.step.index for r in rows])

    async def load(self) -> list[str]:
        """The fragments as the run stands, and the sensor samples of stored steps the
        browser has not drawn."""
        pieces, indices = await anyio.to_thread.run_sync(self._read)
        return pieces + await self._traces(indices)

    def _trace_event(self, session: Session, index: int) -> str | None:
        """A step's `trace` event; its id lets a reconnect resume after it. None if the step
        is not in this worker's view of the database yet."""
        try:
            points = run_view.trace_points(session, self.run_id, index, self.channels)
        except NotFound:
            return None
        return sse("trace", json.dumps({
            "live-rate": {"x": points.t_s, "y": {"0": points.rate_dps}},
            "live-sensor": {"x": points.t_s, "y": {str(i): v for i, v in points.codes.items()}}}),
            event_id=str(index))

    def _one_trace(self, index: int) -> str | None:
        with self.session_factory() as session:
            return self._trace_event(session, index)

    async def _traces(self, indices: list[int]) -> list[str]:
        """The `trace` events of the steps this watcher's charts lack, each rendered once for
        every watcher of the run."""
        events = []
        for index in sorted(i for i in indices if i >= self.next_trace_step):
            key = ("trace", self.run_id, index)
            trace = await self.renders.once(key, partial(self._one_trace, index))
            if trace is None:  # not in that worker's view of the database yet: ask again later
                self.renders.forget(key)
                continue
            events.append(trace)
            self.next_trace_step = index + 1
        return events

    def _status_event(self, status: dict[str, Any] | None, online: bool) -> str:
        state = run_view.live_state(self.loaded_run, online, status, self.steps_stored)
        return sse("status", render_fragment("_partials/run_status.html",
                                             request=self.request, state=state))

    async def status_event(self, status: dict[str, Any]) -> str:
        """The status fragment, rendered once for every watcher of the run in this state."""
        online = self._online()
        key = ("status", self.run_id, self.loaded_run.status, online, self.steps_stored,
               json.dumps(status, sort_keys=True, default=str))
        return await self.renders.once(key, lambda: self._status_event(status, online))

    def _steps_event(self, rows: list[run_view.StepRow]) -> str:
        figure = run_view.response_so_far(rows, self.channels[0] if self.channels else None)
        return sse("steps", render_fragment("_partials/run_steps.html", request=self.request,
                                            rows=rows, channels=self.channels,
                                            response_figure=figure))

    def _steps_now(self) -> tuple[str, list[int]]:
        with self.session_factory() as session:
            rows = run_view.step_rows(run_view.stored_steps(session, self.run_id), self.channels)
        return self._steps_event(rows), [r.step.index for r in rows]

    async def step_events(self, event: StepStored) -> list[str]:
        """After a stored step: the steps fragment (once per step for every watcher) and the
        trace events this watcher's charts lack."""
        fragment, indices = await self.renders.once(("steps", self.run_id, event.index),
                                                    self._steps_now)
        self.steps_stored = len(indices)
        return [fragment, *await self._traces(indices)]

    def _final_event(self) -> str:
        return sse("final", render_fragment("_partials/run_final.html", request=self.request,
                                            run=self.run, oob=True))

    async def final_events(self) -> list[str]:
        events = await self.load()
        return events + [await self.renders.once(("final", self.run_id), self._final_event)]


async def run_events(request: Request, hub: StationHub, session_factory: sessionmaker[Session],
                     renders: SharedRenders, run_id: int,
                     next_trace_step: int) -> AsyncIterator[str]:
    """One run's stream, from `next_trace_step` on for the charts' samples."""
    stream = _RunStream(request, hub, session_factory, renders, run_id, next_trace_step)
    yield RETRY
    deadline_s = time.monotonic() + STREAM_MAX_S
    # Subscribe before reading the database, so no step falls between the two.
    async with Subscriptions({"run": hub.subscribe(run_id=run_id)}) as subscriptions:
        await asyncio.sleep(0)  # let the subscription register
        try:
            initial = await stream.load()
        except NotFound:
            yield sse("final", f"<p class='banner fail'>No run with id {run_id}.</p>")
            return
        for piece in initial:
            yield piece
        if stream.loaded_run.status in RUN_FINISHED:
            for piece in await stream.final_events():
                yield piece
            return
        while (left_s := deadline_s - time.monotonic()) > 0:
            item = await subscriptions.next(min(KEEPALIVE_S, left_s))
            if item is None:
                yield KEEP_ALIVE
                continue
            _tag, event = item
            if isinstance(event, (RunSnapshot, StationStatus)):
                if event.status:
                    yield await stream.status_event(event.status)
            elif isinstance(event, RunBegan):
                for piece in await stream.load():
                    yield piece
            elif isinstance(event, StepStored):
                for piece in await stream.step_events(event):
                    yield piece
            elif isinstance(event, RunFinal):
                for piece in await stream.final_events():
                    yield piece
                return
            else:  # overflow, or the feed ended: the browser reconnects and starts afresh
                return


def _station_names(session_factory: sessionmaker[Session]) -> list[str]:
    with session_factory() as session:
        return [s.name for s in stations.list_stations(session) if not s.revoked]


async def station_events(hub: StationHub, session_factory: sessionmaker[Session],
                         renders: SharedRenders, key: Hashable, event_name: str,
                         render: Callable[[], str]) -> AsyncIterator[str]:
    """`render()` (in a worker thread) on connect and after station events, throttled; one
    render for every watcher of the same `key` woken in the same interval."""
    feed = hub.feed

    async def rendered(since_version: int) -> str:
        return sse(event_name, await renders.since(key, since_version, feed.version, render))

    yield RETRY
    yield await rendered(feed.version)
    names = await anyio.to_thread.run_sync(_station_names, session_factory)
    deadline_s = time.monotonic() + STREAM_MAX_S
    last_sent_s = time.monotonic()
    async with Subscriptions({n: hub.subscribe(station=n) for n in names}) as subscriptions:
        while (left_s := deadline_s - time.monotonic()) > 0:
            item = await subscriptions.next(min(KEEPALIVE_S, left_s))
            if item is None:
                yield KEEP_ALIVE
                continue
            if item[1] is None:
                return
            woken_at = feed.version
            # Coalesce a burst (status every 0.15 s per station) into one render.
            await asyncio.sleep(max(0.0, last_sent_s + DASHBOARD_MIN_INTERVAL_S
                                    - time.monotonic()))
            subscriptions.drain()
            yield await rendered(woken_at)
            last_sent_s = time.monotonic()


def dashboard_renderer(request: Request, hub: StationHub,
                       session_factory: sessionmaker[Session]) -> Callable[[], str]:
    return renderer(request, hub, session_factory, "_partials/dashboard_live.html",
                    dashboard.dashboard)


async def dashboard_now(request: Request, hub: StationHub,
                        session_factory: sessionmaker[Session], renders: SharedRenders,
                        role: str) -> str:
    """The dashboard's live part for a page load: the dashboard stream's latest render for
    `role` if it started within DASHBOARD_MIN_INTERVAL_S (the stream shows nothing fresher),
    else a new render that the streams then share. Before, every page load rendered its own
    beside the streams' shared one, and under `bench load` the dashboard was the slowest page."""
    return await renders.recent(("dashboard", role), DASHBOARD_MIN_INTERVAL_S,
                                hub.feed.version,
                                dashboard_renderer(request, hub, session_factory))


def renderer(request: Request, hub: StationHub, session_factory: sessionmaker[Session],
             template: str, build: Callable[[Session, StationHub], dict[str, Any]]
             ) -> Callable[[], str]:
    """A fragment render with its own database session, for a worker thread."""
    def render() -> str:
        with session_factory() as session:
            return render_fragment(template, request=request, **build(session, hub))
    return render
