"""SQLite serves one server process: a second `wimucal serve` on the same database refuses,
naming the one that has it and what to do, before touching the database; once the first has
gone (even SIGKILLed) a new one starts."""
from __future__ import annotations

import subprocess
import sys

from tests.e2e.conftest import PROJECT_ROOT, ServerProcess
from tests.processes import free_port


def test_a_second_server_on_the_same_sqlite_database_refuses(tmp_path):
    database_url = f"sqlite:///{tmp_path / 'wimucal.db'}"
    first = ServerProcess(database_url, tmp_path / "first").start()
    try:
        second = subprocess.run(
            [sys.executable, "-m", "app.cli", "serve", "--host", "127.0.0.1", "--port",
             str(free_port()), "--database-url", database_url, "--data-dir",
             str(tmp_path / "second")],
            cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=120)
        assert second.returncode == 2
        assert f"another wimucal serve (pid {first.process.pid}) is serving the SQLite " \
               "database" in second.stderr
        assert "PostgreSQL" in second.stderr
    finally:
        first.kill()
    ServerProcess(database_url, tmp_path / "third").start().kill()  # the lock died with it
