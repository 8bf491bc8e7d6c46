"""Group commit: the steps of every station stored in one transaction per group.

Twenty stations each sending a step used to cost twenty transactions, each its own commit
(an fsync on SQLite) and its own worker thread. `StepCommitter.store` queues a step and
waits for its group's commit; one lane stores whatever is queued as one group
(`ingest.store_group`) while the next group gathers behind it, so the group grows with the
load and an idle server commits a lone step at once (no timer). The ack is still sent only
after the commit that holds the step (app/services/agent_gateway.py).
"""
from __future__ import annotations

import asyncio

import anyio.to_thread
from sqlalchemy.orm import Session, sessionmaker

from app.contracts.protocol import Reliable, StepMessage
from app.services import ingest

MAX_GROUP = 64  # steps per transaction: bounds one commit's time and memory


class StepCommitter:
    def __init__(self, session_factory: sessionmaker[Session], max_group: int = MAX_GROUP) -> None:
        self.session_factory = session_factory
        self.max_group = max_group
        self._queued: list[tuple[str, StepMessage, asyncio.Future[ingest.Stored]]] = []
        self._wake = asyncio.Event()
        self._lane: asyncio.Task[None] | None = None
        self.groups = 0  # commits made, for the tests and the bench

    async def store(self, station: str, message: StepMessage) -> ingest.Stored:
        """Store the step with others and commit; raises what `ingest.store` would."""
        future: asyncio.Future[ingest.Stored] = asyncio.get_running_loop().create_future()
        self._queued.append((station, message, future))
        if self._lane is None or self._lane.done():
            self._lane = asyncio.create_task(self._run())
        self._wake.set()
        return await asyncio.shield(future)  # a sender gone mid-commit leaves the group alone

    async def _run(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._queued:
                group, self._queued = (self._queued[:self.max_group],
                                       self._queued[self.max_group:])
                await self._commit(group)

    async def _commit(self, group: list[tuple[str, StepMessage,
                                              asyncio.Future[ingest.Stored]]]) -> None:
        items: list[tuple[str, Reliable]] = [(s, m) for s, m, _ in group]
        try:
            results = await anyio.to_thread.run_sync(ingest.store_group, self.session_factory,
                                                     items)
        except BaseException as exc:  # the lane itself failed (cancelled at shutdown, say)
            for _, _, future in group:
                if not future.done():
                    future.set_exception(exc if isinstance(exc, Exception)
                                         else RuntimeError("the step lane stopped"))
            raise
        self.groups += 1
        for (_, _, future), result in zip(group, results, strict=True):
            if future.done():
                continue
            if isinstance(result, Exception):
                future.set_exception(result)
            else:
                future.set_result(result)
