"""The hub's bus: live events by topic, from whoever publishes to every subscribed watcher.

A topic is `("run", run_id)` or `("station", name)`. Each watcher has its own queue: events
in order, a newer status replacing one not yet delivered (a slow page skips stale states,
never a step), and a watcher SUBSCRIBER_BACKLOG_MAX behind is marked overflowed. Publishing is
synchronous and never waits on a watcher.
"""
from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from app.services.hub_events import BusEvent, StationStatus

SUBSCRIBER_BACKLOG_MAX = 10_000  # a subscriber this far behind is ended with "overflow"

Topic = tuple[str, Any]


def topic(run_id: int | None, station: str | None) -> Topic:
    if (run_id is None) == (station is None):
        raise ValueError("subscribe to exactly one of run_id or station")
    return ("run", run_id) if run_id is not None else ("station", station)


class Subscription:
    """One watcher's queue: events in order, a newer status replacing an undelivered one."""

    def __init__(self) -> None:
        self.events: deque[BusEvent] = deque()
        self.wake = asyncio.Event()
        self.overflowed = False

    def push(self, event: BusEvent) -> None:
        if isinstance(event, StationStatus):
            for i, queued in enumerate(self.events):
                if isinstance(queued, StationStatus):
                    self.events[i] = event
                    return
        if len(self.events) >= SUBSCRIBER_BACKLOG_MAX:
            self.overflowed = True
        else:
            self.events.append(event)
        self.wake.set()

    async def wait(self) -> None:
        """Until an event is queued or the watcher overflowed."""
        while not self.events and not self.overflowed:
            self.wake.clear()
            await self.wake.wait()


class LocalBus:
    """The bus within one server process."""

    def __init__(self) -> None:
        self._subscribers: dict[Topic, set[Subscription]] = {}

    def publish(self, to: Topic, event: BusEvent) -> None:
        for subscription in self._subscribers.get(to, ()):
            subscription.push(event)

    def subscriber_count(self) -> int:
        return sum(len(s) for s in self._subscribers.values())

    @contextmanager
    def subscription(self, to: Topic) -> Iterator[Subscription]:
        """A subscription to `to` for the duration of the block."""
        subscription = Subscription()
        self._subscribers.setdefault(to, set()).add(subscription)
        try:
            yield subscription
        finally:
            subscribers = self._subscribers.get(to)
            if subscribers is not None:
                subscribers.discard(subscription)
                if not subscribers:
                    del self._subscribers[to]
