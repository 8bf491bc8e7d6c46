"""docs/puller.py against a real `wimucal serve` process and the real PostgreSQL, pulling with
an export token while a QA user logged in over HTTP reviews."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
import time
import uuid

import httpx
import psycopg
import pytest

from app.db import PROJECT_ROOT
from app.services import tokens
from tests.fixtures.database import (
    POSTGRES_ADMIN_DSN,
    TEST_PASSWORD,
    _admin,
    _postgres_unavailable,
    add_user,
)
from tests.processes import free_port


def _load_puller():
    spec = importlib.util.spec_from_file_location("puller", PROJECT_ROOT / "docs" / "puller.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def server(database_url, tmp_path):
    port = free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--database-url",
         database_url, "--data-dir", str(tmp_path / "data")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                httpx.get(f"{url}/login", timeout=1).raise_for_status()
                break
            except httpx.HTTPError:
                if process.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(
                        f"server did not start: {process.stdout.read()}") from None
                time.sleep(0.2)
        yield url
    finally:
        process.terminate()
        process.wait(timeout=30)


@pytest.fixture
def target_dsn():
    reason = _postgres_unavailable()
    if reason:
        pytest.skip(reason)
    name = f"wimucal_prod_{uuid.uuid4().hex[:12]}"
    _admin(f'CREATE DATABASE "{name}"')
    yield f"{POSTGRES_ADMIN_DSN.rsplit('/', 1)[0]}/{name}"
    _admin(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture
def export_token(session_factory) -> str:
    with session_factory() as session:
        add_user(session, "qa", "qa")
        _, plaintext = tokens.create_token(session, "production", "export", "test")
        session.commit()
    return plaintext


@pytest.fixture
def qa(server, export_token):
    """A QA reviewer logged in through POST /login, as a script does."""
    with httpx.Client(base_url=server) as client:
        login = client.post("/login", data={"username": "qa", "password": TEST_PASSWORD})
        login.raise_for_status()
        client.headers["X-CSRF-Token"] = login.json()["csrf_token"]
        yield client


def test_puller_upserts_each_record_once(completed_run, server, target_dsn, export_token, qa):
    puller = _load_puller()
    run_id = completed_run("wimu-3")
    calibrations = qa.get(f"/api/v1/runs/{run_id}/calibrations").json()
    by_channel = {c["channel"]: c["id"] for c in calibrations}

    def review(channel, state):
        qa.post(f"/api/v1/calibrations/{by_channel[channel]}/reviews",
                json={"state": state}).raise_for_status()

    review("gyro_z_440", "approved")
    review("gyro_z_2000", "approved")
    assert puller.pull(server, target_dsn, export_token, limit=1) == 2
    assert puller.pull(server, target_dsn, export_token) == 0  # nothing new the second time
    review("gyro_z_2000", "rejected")
    assert puller.pull(server, target_dsn, export_token) == 1
    with psycopg.connect(target_dsn) as connection:
        rows = connection.execute("SELECT channel, event, device_serial, sensitivity "
                                  "FROM wimucal_calibrations ORDER BY channel").fetchall()
    assert [(r[0], r[1], r[2]) for r in rows] == [("gyro_z_2000", "rejected", "WIMU-3"),
                                                   ("gyro_z_440", "approved", "WIMU-3")]
    assert rows[1][3] == pytest.approx(3.719168, rel=1e-2)
