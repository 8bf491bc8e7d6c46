"""Server-sent-events plumbing for the live pages: framing, merged hub feeds, the response.

Every stream ends after STREAM_MAX_S; EventSource then reconnects (after RECONNECT_MS) and is
sent the state afresh. That also picks up stations registered since, and keeps a server that is
shutting down from waiting on an open page. KEEPALIVE_S: an SSE comment, so proxies and the
browser keep a quiet stream open.
"""
from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any

from fastapi.responses import StreamingResponse
from sqlalchemy.orm import Session

from app.services.hub_events import HubEvent

STREAM_MAX_S = 60.0
KEEPALIVE_S = 15.0
RECONNECT_MS = 1000
SSE_HEADERS = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
KEEP_ALIVE = ": keep-alive\n\n"
RETRY = f"retry: {RECONNECT_MS}\n\n"


def sse(event: str, data: str, event_id: str | None = None) -> str:
    """One server-sent event; a multi-line payload becomes several data lines."""
    head = f"event: {event}\n" + (f"id: {event_id}\n" if event_id is not None else "")
    return head + "".join(f"data: {line}\n" for line in (data.splitlines() or [""])) + "\n"


async def _pump(source: AsyncIterator[HubEvent], queue: asyncio.Queue, tag: Any) -> None:
    """Copy one hub subscription into a queue, so the reader can wait with a timeout
    without cancelling the subscription's generator mid-await."""
    async for event in source:
        await queue.put((tag, event))
    await queue.put((tag, None))


class Subscriptions:
    """Several hub subscriptions merged into one queue; closes them all on exit."""

    def __init__(self, sources: dict[Any, AsyncIterator[HubEvent]]) -> None:
        self.queue: asyncio.Queue[tuple[Any, HubEvent | None]] = asyncio.Queue()
        self.tasks = [asyncio.create_task(_pump(s, self.queue, tag)) for tag, s in sources.items()]

    async def next(self, timeout_s: float) -> tuple[Any, HubEvent | None] | None:
        """(tag, event), (tag, None) when that source ended, or None on timeout."""
        try:
            return await asyncio.wait_for(self.queue.get(), timeout_s)
        except TimeoutError:
            return None

    def drain(self) -> None:
        """Drop what is queued (a burst coalesced into one render)."""
        while not self.queue.empty():
            self.queue.get_nowait()

    async def __aenter__(self) -> Subscriptions:
        return self

    async def __aexit__(self, *_exc: object) -> None:
        for task in self.tasks:
            task.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)


def event_stream(session: Session, events: AsyncIterator[str]) -> StreamingResponse:
    # The login check's database session would otherwise stay open (holding a pooled
    # connection) for the whole stream; the stream opens its own sessions as it needs them.
    session.close()
    return StreamingResponse(events, media_type="text/event-stream", headers=SSE_HEADERS)
