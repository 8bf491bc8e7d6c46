"""Browser tests: Debian's Chromium (never a downloaded browser) driven by Playwright against
real processes: the web server under uvicorn on a real database, `wimucal simulate` (the
simulated turntable and WIMU behind ptys) and `wimucal agent` connecting it to the server.

Screenshots go to artifacts/screenshots/ for people to look at.
"""
from __future__ import annotations

import contextlib
import functools
import json
import os
import secrets
import shutil
import subprocess
import sys
from pathlib import Path
from urllib.parse import quote

import httpx
import pytest
from playwright.sync_api import Browser, ConsoleMessage, Page, expect, sync_playwright

from app.auth import passwords
from app.contracts.profiles import get_profile
from app.db import make_engine, make_session_factory
from app.models import User
from tests.processes import free_port, stop_process, wait_until  # noqa: F401 (re-exported)

PROJECT_ROOT = Path(__file__).resolve().parents[2]
SCREENSHOTS = PROJECT_ROOT / "artifacts" / "screenshots"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
STATION = "lab-1"
ADMIN, ADMIN_PASSWORD = "lab-admin", "correct horse battery staple"
# Every fixture server has one user per role (Server.add_users).
OPERATOR, QA = "ann", "quinn"
PASSWORDS = {ADMIN: ADMIN_PASSWORD, OPERATOR: "ann's long turntable passphrase",
             QA: "quinn reviews every calibration"}
ROLES = {ADMIN: "admin", OPERATOR: "operator", QA: "qa"}
# The simulator runs this many simulated seconds per wall second, so the quick profile
# (about 15 s of table time) completes in a few seconds of test time.
SIM_TIME_SCALE = 4.0
START_TIMEOUT_S = 60.0
# Playwright's actions and its expect() assertions wait this long by default (expect's own
# default, 5 s, is less than one request takes on a starved 2-core machine): a last guard.
PAGE_TIMEOUT_MS = 20_000
expect.set_options(timeout=PAGE_TIMEOUT_MS)
# A full-page screenshot of a page that charts live data waits for it to hold still; on a
# starved machine that took longer than PAGE_TIMEOUT_MS. Screenshots are for people.
SCREENSHOT_TIMEOUT_MS = 60_000


class Server:
    """`wimucal serve` on a free port, restartable on the same port and database."""

    def __init__(self, data_dir: Path, database_url: str, token: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.data_dir, self.database_url, self.token = data_dir, database_url, token
        self.log = data_dir / "server.log"
        self.process: subprocess.Popen | None = None

    def env(self) -> dict[str, str]:
        return {**os.environ, "WIMUCAL_DATA_DIR": str(self.data_dir),
                "WIMUCAL_DATABASE_URL": self.database_url,
                "WIMUCAL_STATION_TOKENS": json.dumps({STATION: self.token})}

    def add_users(self) -> None:
        """One user per role, written to the (migrated) database before the server starts.
        `wimucal user add` itself is tested in tests/app/test_users_cli.py; three of its
        processes cost each browser test ~5 s of CPU."""
        engine = make_engine(self.database_url)
        try:
            with make_session_factory(engine)() as session:
                for username, role in ROLES.items():
                    session.add(User(username=username, role=role, disabled=False,
                                     failed_logins=0, password_hash=_password_hash(username)))
                session.commit()
        finally:
            engine.dispose()

    def api(self) -> httpx.Client:
        """A logged-in REST client (session cookie + CSRF header), as a script would use."""
        client = httpx.Client(base_url=self.url, timeout=10)
        me = client.post("/login", data={"username": ADMIN, "password": ADMIN_PASSWORD},
                         headers={"Accept": "application/json"})
        me.raise_for_status()
        client.headers["X-CSRF-Token"] = me.json()["csrf_token"]
        return client

    def start(self) -> None:
        env = self.env()
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--host", "127.0.0.1",
             "--port", str(self.port)], cwd=PROJECT_ROOT, env=env,
            stdout=self.log.open("ab"), stderr=subprocess.STDOUT)
        wait_until(self._ready, START_TIMEOUT_S, f"the server on {self.url} ({self.log})")

    def _ready(self) -> bool:
        if self.process.poll() is not None:
            raise AssertionError(f"the server exited: {self.log.read_text()[-3000:]}")
        try:
            return httpx.get(self.url + "/readyz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    def stop(self) -> None:
        # SIGKILL: a restart must survive the server vanishing, as in a crash or power cut.
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(10)

    def station_online(self) -> bool:
        api = self.api()
        try:
            stations = api.get("/api/v1/stations").json()
        finally:
            api.close()
        return any(s["name"] == STATION and s["online"] for s in stations)


# Per module, not per session: Playwright's sync API runs an asyncio loop in the main thread
# for as long as it is started, and any later test in the same xdist worker that calls
# asyncio.run() then fails ("cannot be called from a running event loop").
@pytest.fixture(scope="module")
def browser() -> Browser:
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium package "
                    "(`make system-deps`); a browser downloaded by a tool is never used")
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


def csp_violation(message: ConsoleMessage) -> str | None:
    """Chromium's console report of something the Content-Security-Policy refused, if it is one."""
    text = message.text
    return text if "Content Security Policy" in text or "Content-Security-Policy" in text else None


@pytest.fixture
def page(browser: Browser) -> Page:
    """A page in a fresh context; every browser test fails if the Content-Security-Policy
    refused anything on any page it loaded (an inline script, eval, a style, a connection)."""
    # A lab monitor: 1920 x 1080 at the page's own (large) type sizes.
    context = browser.new_context(viewport={"width": 1600, "height": 1000})
    page = context.new_page()
    page.set_default_timeout(PAGE_TIMEOUT_MS)
    violations: list[str] = []
    page.on("console", lambda message: violations.append(v) if (v := csp_violation(message))
            else None)
    yield page
    context.close()
    assert not violations, f"the Content-Security-Policy refused: {violations}"


@functools.cache
def _password_hash(username: str) -> str:
    return passwords.hash_password(PASSWORDS[username])


@pytest.fixture
def server(tmp_path, _migrated_sqlite) -> Server:
    database = tmp_path / "wimucal.db"
    shutil.copyfile(_migrated_sqlite, database)  # the schema at head (tests/fixtures/database.py)
    server = Server(tmp_path, f"sqlite:///{database}", secrets.token_urlsafe(32))
    server.add_users()
    server.start()
    yield server
    server.stop()


@pytest.fixture
def sim_time_scale() -> float:
    """The station's simulated seconds per wall second; a module may override it."""
    return SIM_TIME_SCALE


@contextlib.contextmanager
def running_station(server: Server, tmp_path: Path, *, seed: int = 5,
                    time_scale: float = SIM_TIME_SCALE, simulate_args: tuple[str, ...] = ()):
    """The simulated turntable + WIMU and its agent, connected to `server`; yields the
    simulator's ports (turntable, base_station, truth, control)."""
    simulator = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "simulate", "--seed", str(seed), "--time-scale",
         str(time_scale), *simulate_args], cwd=PROJECT_ROOT,
        stdout=subprocess.PIPE, stderr=(tmp_path / "simulate.log").open("ab"), text=True)
    agent = None
    try:
        ports = json.loads(simulator.stdout.readline())
        agent = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "agent", "--server", server.url,
             "--turntable", ports["turntable"], "--base-station", ports["base_station"],
             "--data-dir", str(tmp_path / "agent-data"), "--station-name", STATION],
            cwd=PROJECT_ROOT, env={**os.environ, "WIMUCAL_STATION_TOKEN": server.token},
            stdout=(tmp_path / "agent.log").open("ab"), stderr=subprocess.STDOUT)
        wait_until(server.station_online, START_TIMEOUT_S, f"station {STATION} online")
        yield ports
    finally:
        if agent is not None:
            stop_process(agent)
        stop_process(simulator)


@pytest.fixture
def station(server: Server, tmp_path, sim_time_scale: float):
    """The simulated turntable + WIMU (mounted +z) and its agent, connected to `server`."""
    with running_station(server, tmp_path, time_scale=sim_time_scale,
                         simulate_args=("--orientation", "+z")) as ports:
        yield ports


def screenshot(page: Page, name: str) -> Path:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=True, timeout=SCREENSHOT_TIMEOUT_MS)
    return path


def log_in(page: Page, server: Server, username: str, next_path: str = "/") -> None:
    """Through the login form, as a person would; lands on `next_path`."""
    page.goto(f"{server.url}/login?next={quote(next_path, safe='')}")
    page.fill("#username", username)
    page.fill("#password", PASSWORDS[username])
    page.get_by_test_id("login").click()
    page.wait_for_url(f"{server.url}{next_path}")


def log_out(page: Page) -> None:
    page.get_by_test_id("logout").click()
    page.wait_for_url("**/login")


def choose_profile(page: Page, name: str) -> None:
    """Pick `name` on the start form and wait for the server's answer: the profile's hint."""
    page.select_option("#profile", name)
    expect(page.get_by_test_id("profile-hint")).to_have_text(get_profile(name).description)
