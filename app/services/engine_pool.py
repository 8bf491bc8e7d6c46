"""Where the calibration engine runs for a server: in worker processes, never holding the
server's GIL. Every run's end is an analysis of numpy and Python (a process's first also
imports scipy, ~1.2 CPU-s); in the server's own threads that was 22 % of the process's samples
under `bench load` (py-spy), and step acks and page renders waited for the GIL behind it.

A server starts the pool in its lifespan (app/main.py, Settings.engine_workers) and stops it
with it; a worker process is spawned at the first analysis, not at start-up. Without a pool
(the CLI, scripts, tests calling the services, engine_workers = 0) the engine runs in the
caller's thread, as it does when a worker process died: that analysis is not lost, and the
next one gets a new pool. A worker exits by itself once its server is gone (SIGKILLed, say).
"""
from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from app.calibration.engine import calibrate_run
from app.contracts.calibration import ChannelCalibration
from app.contracts.rundir import RunData

log = logging.getLogger(__name__)

_workers = 0
_pool: ProcessPoolExecutor | None = None
_lock = threading.Lock()  # two runs ending at once start one pool
# How often a worker checks that the server that started it is still there.
PARENT_POLL_S = 1.0


def _exit_with_parent(parent_pid: int) -> None:
    """In each worker: exit once the server is gone. A server that is SIGKILLed (or crashes)
    never shuts its pool down, and its worker would wait for work for ever."""
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(0)
    threading.Thread(target=watch, name="exit-with-server", daemon=True).start()


def start(workers: int) -> None:
    """Run the engine in `workers` processes from now on (0: in the caller's thread)."""
    global _workers
    stop()
    with _lock:
        _workers = workers


def stop() -> None:
    """Back to the caller's thread; waits for the analyses under way."""
    global _workers, _pool
    with _lock:
        pool, _pool, _workers = _pool, None, 0
    if pool is not None:
        pool.shutdown(wait=True)


def _running_pool() -> ProcessPoolExecutor | None:
    global _pool
    with _lock:
        if _workers and _pool is None:
            # spawn, not fork: the server has threads (a fork copies the locks they hold).
            _pool = ProcessPoolExecutor(_workers,
                                        mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_exit_with_parent,
                                        initargs=(os.getpid(),))
        return _pool


def calibrate(run: RunData, *, method: str, threshold: float | None) -> list[ChannelCalibration]:
    """calibrate_run(run, method=..., threshold=...), in a worker process when there is a pool;
    raises what calibrate_run raises."""
    global _pool
    pool = _running_pool()
    if pool is None:
        return calibrate_run(run, method=method, threshold=threshold)
    try:
        return pool.submit(calibrate_run, run, method=method, threshold=threshold).result()
    except BrokenProcessPool:
        log.exception("the engine's worker process died; analysing in this thread, and the "
                      "next analysis starts a new worker")
        with _lock:
            if _pool is pool:
                _pool = None
        return calibrate_run(run, method=method, threshold=threshold)
