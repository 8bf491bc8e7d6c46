"""One render per event, however many pages watch: the live streams share their fragments.

Fifty browsers watching twenty runs used to render the same fragment fifty times per event,
on the event loop or in the worker threads that ingest also needs. A `SharedRenders` runs
each distinct render once, in a worker thread, and hands the same string to every watcher
that asks for it:
- `once(key, render)`: the key names everything the fragment depends on (a run's step
  count, a status, a role); the first asker renders, the others await that render.
- `since(key, version, current, render)`: for the dashboard, re-rendered on any station event.
  A render started at feed version >= `version` (the feed's version when the watcher was
  woken) shows every event that woke it, so watchers woken in the same interval share one.
- `recent(key, max_age_s, current, render)`: for the dashboard page itself, the latest render
  of `key` if it started at most `max_age_s` ago (its live stream is throttled as much), so a
  page load shares the streams' render instead of making its own.
The render runs as its own task, so a watcher that goes away mid-render does not cancel it
for the others. Entries are kept for the MAX_ENTRIES latest keys.
"""
from __future__ import annotations

import asyncio
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

import anyio.to_thread

MAX_ENTRIES = 512  # a steps fragment with its chart is tens of kB: bounds the memory


def _failed(task: asyncio.Task[Any]) -> bool:
    return task.done() and (task.cancelled() or task.exception() is not None)


class SharedRenders:
    def __init__(self, max_entries: int = MAX_ENTRIES) -> None:
        self.max_entries = max_entries
        self._once: OrderedDict[Hashable, asyncio.Task[Any]] = OrderedDict()
        # key -> (feed version, monotonic start time, render) of its latest render
        self._latest: dict[Hashable, tuple[int, float, asyncio.Task[Any]]] = {}
        self.renders = 0  # how many renders ran (the tests and the bench read it)

    def _start(self, render: Callable[[], Any]) -> asyncio.Task[Any]:
        self.renders += 1
        return asyncio.ensure_future(anyio.to_thread.run_sync(render))

    async def once(self, key: Hashable, render: Callable[[], Any]) -> Any:
        task = self._once.get(key)
        if task is None or _failed(task):
            task = self._once[key] = self._start(render)
            while len(self._once) > self.max_entries:
                self._once.popitem(last=False)
        else:
            self._once.move_to_end(key)
        return await asyncio.shield(task)

    def forget(self, key: Hashable) -> None:
        """Drop a result that must be rendered again (it was read too early, say)."""
        self._once.pop(key, None)

    async def since(self, key: Hashable, version: int, current: int,
                    render: Callable[[], Any]) -> Any:
        entry = self._latest.get(key)
        if entry is None or entry[0] < version or _failed(entry[2]):
            entry = self._latest_render(key, current, render)
        return await asyncio.shield(entry[2])

    async def recent(self, key: Hashable, max_age_s: float, current: int,
                     render: Callable[[], Any]) -> Any:
        entry = self._latest.get(key)
        if entry is None or time.monotonic() - entry[1] > max_age_s or _failed(entry[2]):
            entry = self._latest_render(key, current, render)
        return await asyncio.shield(entry[2])

    def _latest_render(self, key: Hashable, current: int,
                       render: Callable[[], Any]) -> tuple[int, float, asyncio.Task[Any]]:
        entry = self._latest[key] = (current, time.monotonic(), self._start(render))
        return entry
