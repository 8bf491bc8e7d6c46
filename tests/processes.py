"""Helpers for tests that run real processes on loopback: a free port, waiting for a
condition, stopping a child the way an operator would (SIGTERM, then SIGKILL), and finding a
system tool (failing under CI=true when it is missing)."""
from __future__ import annotations

import itertools
import os
import shutil
import signal
import socket
import subprocess
import time

import pytest


def system_tool(name: str) -> str:
    """The path of a system tool a test needs; missing, the test fails under CI=true (nothing
    needed is skipped there) and is skipped with the reason elsewhere."""
    found = shutil.which(name)
    if found is None:
        message = f"{name} is missing: `make system-deps` installs it"
        if os.environ.get("CI") == "true":
            pytest.fail(message)
        pytest.skip(message)
    return found


# Ports handed to servers that bind them later: each pytest-xdist worker draws from its own
# block below Linux's ephemeral range (32768-60999), so no other worker, and no outgoing
# connection, can take a port between this check and the server's bind.
_PORT_BASE, _PORTS_PER_WORKER = 20_000, 1_000
_next_port = itertools.count()


def free_port() -> int:
    """A loopback port nobody listens on, from this test process's own block."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw")
    first = _PORT_BASE + int(worker) * _PORTS_PER_WORKER
    for _ in range(_PORTS_PER_WORKER):
        port = first + next(_next_port) % _PORTS_PER_WORKER
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:  # someone's listening there (another service of this machine)
                continue
            return port
    raise AssertionError(f"no free port in {first}..{first + _PORTS_PER_WORKER - 1}")


def wait_until(predicate, timeout_s: float, what: str, interval_s: float = 0.1):
    """The predicate's first truthy result; AssertionError naming `what` on timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        result = predicate()
        if result:
            return result
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def stop_process(process: subprocess.Popen, timeout_s: float = 15.0) -> int:
    """SIGTERM (the process's clean stop), then SIGKILL if it does not exit; its status."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout_s)
    return process.returncode
