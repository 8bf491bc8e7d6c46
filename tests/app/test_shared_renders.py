"""One render per event however many watchers ask; a failed render is not kept; a render
started before the event that woke a watcher is not handed to it."""
from __future__ import annotations

import asyncio
import threading

import pytest

from app.pages.shared_renders import SharedRenders


def test_fifty_watchers_of_one_event_share_one_render():
    calls = []
    release = threading.Event()

    def render() -> str:
        calls.append(1)
        release.wait(10)  # every watcher asks while the render is still running
        return "<tr>step 3</tr>"

    async def watchers() -> list[str]:
        renders = SharedRenders()
        asks = [asyncio.ensure_future(renders.once(("steps", 7, 3), render)) for _ in range(50)]
        await asyncio.sleep(0)
        release.set()
        return await asyncio.gather(*asks)

    assert asyncio.run(watchers()) == ["<tr>step 3</tr>"] * 50
    assert len(calls) == 1


def test_a_failed_render_is_rendered_again_for_the_next_watcher():
    outcomes = iter([RuntimeError("database gone"), "ok"])

    def render() -> str:
        outcome = next(outcomes)
        if isinstance(outcome, Exception):
            raise outcome
        return outcome

    async def twice() -> str:
        renders = SharedRenders()
        with pytest.raises(RuntimeError, match="database gone"):
            await renders.once("key", render)
        return await renders.once("key", render)

    assert asyncio.run(twice()) == "ok"


def test_since_shares_a_render_started_after_the_waking_event_only():
    async def dashboard() -> tuple[str, str, str, int]:
        renders = SharedRenders()
        state = {"text": "v1"}
        first = await renders.since("dashboard", 1, 1, lambda: state["text"])
        state["text"] = "v2"
        shared = await renders.since("dashboard", 1, 2, lambda: state["text"])  # woken at 1
        fresh = await renders.since("dashboard", 2, 2, lambda: state["text"])   # woken at 2
        return first, shared, fresh, renders.renders

    assert asyncio.run(dashboard()) == ("v1", "v1", "v2", 2)


def test_recent_shares_a_render_younger_than_its_age_and_the_stream_shares_it_back():
    async def page_loads() -> tuple[str, str, str, str, int]:
        renders = SharedRenders()
        state = {"text": "v1"}
        first = await renders.recent("dashboard", 60.0, 1, lambda: state["text"])
        state["text"] = "v2"
        shared = await renders.recent("dashboard", 60.0, 5, lambda: state["text"])
        fresh = await renders.recent("dashboard", 0.0, 5, lambda: state["text"])  # too old
        woken = await renders.since("dashboard", 5, 5, lambda: state["text"])  # page's, at 5
        return first, shared, fresh, woken, renders.renders

    assert asyncio.run(page_loads()) == ("v1", "v1", "v2", "v2", 2)
