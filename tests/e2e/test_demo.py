"""`wimucal demo` as a real process on a free port: it prints the URL, a login and an API token
that work, and Ctrl-C or SIGTERM ends it with every child process (simulator, agent) gone."""
from __future__ import annotations

import re
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from tests.e2e.conftest import PROJECT_ROOT, START_TIMEOUT_S
from tests.processes import free_port, wait_until

BANNER = re.compile(r"open (?P<url>http://\S+)\n\s+login:\s+(?P<username>\S+) / "
                    r"(?P<password>\S+)\s.*\n\s+API token:\s+(?P<token>wmc_\S+)\s")
BANNER_LINES = 4


def _descendants(pid: int) -> set[int]:
    found, pending = set(), [pid]
    while pending:
        parent = pending.pop()
        for task in Path(f"/proc/{parent}/task").glob("*"):
            children = (task / "children").read_text().split()
            pending.extend(int(c) for c in children)
            found.update(int(c) for c in children)
    return found


def _alive(pid: int) -> bool:
    stat = Path(f"/proc/{pid}/stat")
    # A zombie ("Z") has exited; only its parent's wait is missing.
    return stat.exists() and stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM])
def test_demo_prints_a_working_url_login_and_token_and_stops_cleanly(tmp_path, stop_signal):
    demo = subprocess.Popen([sys.executable, "-m", "app.cli", "demo", "--port",
                             str(free_port()), "--data-dir", str(tmp_path)],
                            cwd=PROJECT_ROOT, stdout=subprocess.PIPE,
                            stderr=(tmp_path / "demo.log").open("ab"), text=True)
    try:
        banner = "".join(demo.stdout.readline() for _ in range(BANNER_LINES))
        found = BANNER.search(banner)
        assert found, (banner, (tmp_path / "demo.log").read_text())
        url, token = found["url"], found["token"]
        wait_until(lambda: _answers(url), START_TIMEOUT_S, f"the demo on {url}")
        login = httpx.post(url + "/login", data={"username": found["username"],
                                                 "password": found["password"], "next": "/"},
                           headers={"Accept": "application/json"})
        assert login.status_code == 200 and login.json()["username"] == "demo", login.text
        bearer = {"Authorization": f"Bearer {token}"}
        export = httpx.get(url + "/api/v1/export/calibrations", headers=bearer)
        assert export.status_code == 200 and export.json()["records"] == [], export.text
        wait_until(lambda: any(s["name"] == "demo-station" and s["online"] for s in httpx.get(
            url + "/api/v1/stations", headers=bearer).json()), START_TIMEOUT_S,
            "demo-station online")
        children = _descendants(demo.pid)
        assert len(children) >= 2  # the simulator and the agent
        demo.send_signal(stop_signal)
        assert demo.wait(60) == 0
        assert [pid for pid in children if _alive(pid)] == []
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()


def _answers(url: str) -> bool:
    try:
        return httpx.get(url + "/login").status_code == 200
    except httpx.HTTPError:
        return False
