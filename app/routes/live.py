"""Server-sent events for the live pages, built on the station hub's `subscribe`.

The server pushes HTML fragments (named SSE events swapped by htmx's SSE extension) and, for
the live charts, small JSON "trace" events that static/js/wimucal.js appends to plotly traces:
- /live/runs/{id}: `status` (lights, table rate, progress, packet counts), `steps` (per-step
  mean ± std and the response so far), `trace` (one per stored step: its thinned samples for
  the table-rate and sensor charts, with the step index as event id), and a distinct `final`,
  after which the stream ends.
- /live/dashboard and /live/stations: the dashboard's live part or the station cards,
  re-rendered on any station event, at most every DASHBOARD_MIN_INTERVAL_S.

Every stream needs a login (without one it is a 401: EventSource then stops, where a redirect
would make it retry against the login page). Every stream ends after STREAM_MAX_S; EventSource
then reconnects (after `retry`) and is sent the state afresh. That also picks up stations
registered since, and keeps a server that is shutting down from waiting on an open page. A page
reloaded, or reconnecting after a server restart, is therefore brought up to date from the
database and the hub's latest snapshot.
"""
from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from typing import Any

import anyio.to_thread
from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from app.deps import CurrentUser, SessionDep
from app.models import RUN_FINISHED, Run
from app.pages import dashboard, run_view
from app.pages.templating import render_fragment
from app.services import NotFound, runs, stations

router = APIRouter(prefix="/live")
STREAM_MAX_S = 60.0
KEEPALIVE_S = 15.0          # an SSE comment, so proxies and the browser keep the stream open
RECONNECT_MS = 1000         # EventSource's wait before it reconnects
DASHBOARD_MIN_INTERVAL_S = 0.5
SSE_HEADERS = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}


def sse(event: str, data: str, event_id: str | None = None) -> str:
    """One server-sent event; a multi-line payload becomes several data lines."""
    head = f"event: {event}\n" + (f"id: {event_id}\n" if event_id is not None else "")
    return head + "".join(f"data: {line}\n" for line in (data.splitlines() or [""])) + "\n"


async def _pump(source: AsyncIterator[dict], queue: asyncio.Queue, tag: Any) -> None:
    """Copy one hub subscription into a queue, so the reader can wait with a timeout
    without cancelling the subscription's generator mid-await."""
    async for event in source:
        await queue.put((tag, event))
    await queue.put((tag, None))


class _Subscriptions:
    """Several hub subscriptions merged into one queue; closes them all on exit."""

    def __init__(self, sources: dict[Any, AsyncIterator[dict]]) -> None:
        self.queue: asyncio.Queue = asyncio.Queue()
        self.tasks = [asyncio.create_task(_pump(s, self.queue, tag)) for tag, s in sources.items()]

    async def next(self, timeout_s: float) -> tuple[Any, dict | None] | None:
        """(tag, event), (tag, None) when that source ended, or None on timeout."""
        try:
            return await asyncio.wait_for(self.queue.get(), timeout_s)
        except TimeoutError:
            return None

    async def __aenter__(self) -> _Subscriptions:
        return self

    async def __aexit__(self, *_exc) -> None:
        for task in self.tasks:
            task.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)


# ---- one run ------------------------------------------------------------------------------


class _RunStream:
    """Renders one run's fragments; database work runs in a worker thread."""

    def __init__(self, request: Request, run_id: int, next_trace_step: int) -> None:
        self.request, self.run_id = request, run_id
        # The first step whose samples the browser's charts lack: steps before it
        # were drawn by the page, or sent on this stream or an earlier one (Last-Event-ID).
        self.next_trace_step = next_trace_step
        self.hub = request.app.state.hub
        self.session_factory = request.app.state.session_factory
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
        return (self.hub is not None
                and self.loaded_run.station.name in self.hub.online_stations())

    def load(self) -> list[str]:
        """Read the run from the database: the status and steps fragments as they stand, and
        the sensor samples of stored steps the browser has not drawn."""
        with self.session_factory() as session:
            self.run = run = runs.get_run(session, self.run_id)
            _ = run.station, run.device  # loaded now: the fragments use them after the session
            self.channels = run_view.watched_channels(run)
            rows = run_view.step_rows(run_view.stored_steps(session, self.run_id), self.channels)
            traces = self._sensor_traces(session, [r.step.index for r in rows])
        self.steps_stored = len(rows)
        status = run_view.live_status(self.hub, run)
        return [self.status_event(status), self._steps_event(rows), *traces]

    def _sensor_traces(self, session, indices: list[int]) -> list[str]:
        """A `trace` event per step not yet drawn; its id lets a reconnect resume after it."""
        events = []
        for index in sorted(i for i in indices if i >= self.next_trace_step):
            try:
                points = run_view.trace_points(session, self.run_id, index, self.channels)
            except NotFound:  # published before this worker's view of the database
                continue
            events.append(sse("trace", json.dumps({
                "live-rate": {"x": points.t_s, "y": {"0": points.rate_dps}},
                "live-sensor": {"x": points.t_s,
                                "y": {str(i): v for i, v in points.codes.items()}}}),
                event_id=str(index)))
            self.next_trace_step = index + 1
        return events

    def status_event(self, status: dict | None) -> str:
        state = run_view.live_state(self.loaded_run, self._online(), status, self.steps_stored)
        return sse("status", render_fragment("_partials/run_status.html",
                                             request=self.request, state=state))

    def _steps_event(self, rows) -> str:
        figure = run_view.response_so_far(rows, self.channels[0] if self.channels else None)
        return sse("steps", render_fragment("_partials/run_steps.html", request=self.request,
                                            rows=rows, channels=self.channels,
                                            response_figure=figure))

    def step_events(self) -> list[str]:
        with self.session_factory() as session:
            rows = run_view.step_rows(run_view.stored_steps(session, self.run_id), self.channels)
            traces = self._sensor_traces(session, [r.step.index for r in rows])
        self.steps_stored = len(rows)
        return [self._steps_event(rows), *traces]

    def final_events(self) -> list[str]:
        events = self.load()
        return events + [sse("final", render_fragment("_partials/run_final.html",
                                                      request=self.request, run=self.run,
                                                      oob=True))]


async def _run_events(request: Request, run_id: int,
                      next_trace_step: int) -> AsyncIterator[str]:
    stream = _RunStream(request, run_id, next_trace_step)
    yield f"retry: {RECONNECT_MS}\n\n"
    deadline_s = time.monotonic() + STREAM_MAX_S
    # Subscribe before reading the database, so no step falls between the two.
    async with _Subscriptions({"run": request.app.state.hub.subscribe(run_id=run_id)}) \
            as subscriptions:
        await asyncio.sleep(0)  # let the subscription register
        try:
            initial = await anyio.to_thread.run_sync(stream.load)
        except NotFound:
            yield sse("final", f"<p class='banner fail'>No run with id {run_id}.</p>")
            return
        for piece in initial:
            yield piece
        if stream.loaded_run.status in RUN_FINISHED:
            for piece in await anyio.to_thread.run_sync(stream.final_events):
                yield piece
            return
        while (left_s := deadline_s - time.monotonic()) > 0:
            item = await subscriptions.next(min(KEEPALIVE_S, left_s))
            if item is None:
                yield ": keep-alive\n\n"
                continue
            _tag, event = item
            kind = event["type"] if event else "overflow"
            if event is not None and kind in ("snapshot", "status"):
                status = event.get("status") if kind == "snapshot" else event
                if status:
                    yield stream.status_event(status)
            elif kind == "run_started":
                for piece in await anyio.to_thread.run_sync(stream.load):
                    yield piece
            elif kind == "step":
                for piece in await anyio.to_thread.run_sync(stream.step_events):
                    yield piece
            elif kind == "final":
                for piece in await anyio.to_thread.run_sync(stream.final_events):
                    yield piece
                return
            else:  # overflow, or the feed ended: the browser reconnects and starts afresh
                return


def _event_stream(session, events: AsyncIterator[str]) -> StreamingResponse:
    # The login check's database session would otherwise stay open (holding a pooled
    # connection) for the whole stream; the stream opens its own sessions as it needs them.
    session.close()
    return StreamingResponse(events, media_type="text/event-stream", headers=SSE_HEADERS)


@router.get("/runs/{run_id}")
async def stream_run(request: Request, session: SessionDep, _user: CurrentUser, run_id: int,
                     drawn_steps: int = 0):
    """`drawn_steps`: how many steps' samples the page drew when it was rendered."""
    last_event_id = request.headers.get("Last-Event-ID", "")
    next_trace_step = max(drawn_steps, int(last_event_id) + 1 if last_event_id.isdigit() else 0)
    return _event_stream(session, _run_events(request, run_id, next_trace_step))


# ---- dashboard and stations ----------------------------------------------------------------


def _station_names(session_factory) -> list[str]:
    with session_factory() as session:
        return [s.name for s in stations.list_stations(session) if not s.revoked]


async def _station_events(request: Request, event_name: str, render) -> AsyncIterator[str]:
    """`render()` (in a worker thread) on connect and after station events, throttled."""
    hub, session_factory = request.app.state.hub, request.app.state.session_factory
    yield f"retry: {RECONNECT_MS}\n\n"
    yield sse(event_name, await anyio.to_thread.run_sync(render))
    if hub is None:
        return
    names = await anyio.to_thread.run_sync(_station_names, session_factory)
    deadline_s = time.monotonic() + STREAM_MAX_S
    last_sent_s = time.monotonic()
    async with _Subscriptions({n: hub.subscribe(station=n) for n in names}) as subscriptions:
        while (left_s := deadline_s - time.monotonic()) > 0:
            item = await subscriptions.next(min(KEEPALIVE_S, left_s))
            if item is None:
                yield ": keep-alive\n\n"
                continue
            if item[1] is None:
                return
            # Coalesce a burst (status every 0.15 s per station) into one render.
            await asyncio.sleep(max(0.0, last_sent_s + DASHBOARD_MIN_INTERVAL_S
                                    - time.monotonic()))
            while not subscriptions.queue.empty():
                subscriptions.queue.get_nowait()
            yield sse(event_name, await anyio.to_thread.run_sync(render))
            last_sent_s = time.monotonic()


def _renderer(request: Request, template: str, build):
    def render() -> str:
        with request.app.state.session_factory() as session:
            return render_fragment(template, request=request,
                                   **build(session, request.app.state.hub))
    return render


@router.get("/dashboard")
async def stream_dashboard(request: Request, session: SessionDep, _user: CurrentUser):
    render = _renderer(request, "_partials/dashboard_live.html", dashboard.dashboard)
    return _event_stream(session, _station_events(request, "dashboard", render))


@router.get("/stations")
async def stream_stations(request: Request, session: SessionDep, _user: CurrentUser):
    render = _renderer(request, "_partials/station_cards.html",
                       lambda s, h: {"stations": dashboard.station_cards(s, h)})
    return _event_stream(session, _station_events(request, "stations", render))
