"""Database fixtures for every server test, over both SQLite and PostgreSQL.

`database_url` is parametrized: a temporary SQLite file, and a fresh PostgreSQL database on
127.0.0.1:5432 (trust auth, user postgres) dropped afterwards. Under CI=true a PostgreSQL that
cannot be reached fails the test; elsewhere it is skipped with the reason.
Built on it: `engine` and `session_factory` (schema migrated by Alembic), `settings` (explicit,
never from the environment), `app` (create_app), `client` (FastAPI's TestClient, logged out)
and `client_as(role)`: a TestClient logged in as a user of that role, sending the session's
CSRF token on every request as the pages' htmx does.
"""
from __future__ import annotations

import contextlib
import functools
import os
import uuid

import psycopg
import pytest
from fastapi.testclient import TestClient

from app.auth import csrf, passwords, sessions
from app.db import make_engine, make_session_factory, upgrade_database
from app.main import create_app
from app.models import User
from app.settings import Settings

POSTGRES_ADMIN_DSN = os.environ.get("WIMUCAL_TEST_POSTGRES",
                                    "postgresql://postgres@127.0.0.1:5432/test")


@functools.cache
def _postgres_unavailable() -> str | None:
    try:
        psycopg.connect(POSTGRES_ADMIN_DSN, connect_timeout=3).close()
    except psycopg.Error as exc:
        return f"PostgreSQL at {POSTGRES_ADMIN_DSN} unavailable: {exc}".strip()
    return None


def _admin(sql: str) -> None:
    with psycopg.connect(POSTGRES_ADMIN_DSN, autocommit=True) as connection:
        connection.execute(sql)


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'wimucal.db'}"
        return
    reason = _postgres_unavailable()
    if reason:
        if os.environ.get("CI") == "true":
            pytest.fail(f"{reason} (CI=true: the PostgreSQL tests must run)")
        pytest.skip(reason)
    name = f"wimucal_test_{uuid.uuid4().hex[:12]}"
    _admin(f'CREATE DATABASE "{name}"')
    base = POSTGRES_ADMIN_DSN.rsplit("/", 1)[0].replace("postgresql://",
                                                        "postgresql+psycopg://", 1)
    try:
        yield f"{base}/{name}"
    finally:
        _admin(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture
def engine(database_url):
    upgrade_database(database_url)
    engine = make_engine(database_url)
    yield engine
    engine.dispose()


@pytest.fixture
def session_factory(engine):
    return make_session_factory(engine)


@pytest.fixture
def session(session_factory):
    with session_factory() as session:
        yield session


@pytest.fixture
def settings(database_url, tmp_path):
    return Settings(data_dir=tmp_path / "data", database_url=database_url)


@pytest.fixture
def app(settings):
    app = create_app(settings)
    yield app
    app.state.engine.dispose()


@pytest.fixture
def client(app):
    with TestClient(app) as client:
        yield client


TEST_PASSWORD = "correct-horse-battery-staple"


@functools.cache
def shared_password_hash() -> str:
    # One argon2 hash (~0.1-0.4 s) for the whole test run instead of one per user; the login
    # tests (test_auth.py) hash and verify for real.
    return passwords.hash_password(TEST_PASSWORD)


def add_user(session, username: str, role: str) -> User:
    """A user whose password is TEST_PASSWORD."""
    user = User(username=username, role=role, password_hash=shared_password_hash(),
                disabled=False, failed_logins=0)
    session.add(user)
    session.flush()
    return user


@pytest.fixture
def client_as(app, session_factory):
    """Factory: client_as(role, username=role) is a TestClient logged in as a new user."""
    with contextlib.ExitStack() as stack:
        def make(role: str, username: str | None = None) -> TestClient:
            with session_factory() as session:
                user = add_user(session, username or role, role)
                cookie = sessions.start_session(session, user, app.state.settings)
                session.commit()
            client = stack.enter_context(TestClient(app))
            client.cookies.set(sessions.SESSION_COOKIE, cookie)
            client.headers[csrf.CSRF_HEADER] = csrf.token_for(app.state.settings.secret_key,
                                                              cookie)
            return client
        yield make


# ---- a synthetic unit on the quick profile ------------------------------------------------
# Known truth, so tests can check what the engine and the export return: every gyro reads
# ZERO_RATE_LSB at rest; the aligned (z, the table axis) 440 deg/s output gains
# SENSITIVITY_LSB_PER_DPS per deg/s, the 2000 deg/s output a quarter of it.
from agent.devices.interfaces import CHANNELS  # noqa: E402

import numpy as np  # noqa: E402

ZERO_RATE_LSB = 2211.84
SENSITIVITY_LSB_PER_DPS = 3.719168
QUICK_RATES_DPS = (0.0, -300.0, -150.0, 150.0, 300.0, 0.0)
SAMPLE_RATE_HZ = 200.0
SAMPLES_PER_STEP = 200


def quick_header(serial: str) -> dict:
    return {"format": "wimucal-run/1", "device_serial": serial, "device_model": "WIMU-T1",
            "stimulus": "rate", "radius_m": None, "centripetal_sign": None,
            "sample_rate_hz": SAMPLE_RATE_HZ, "orientation": "+z", "profile": "quick",
            "software_version": "test-1",
            "channels": [{"name": n, "kind": k, "unit": u} for n, k, u in CHANNELS],
            "steps": [], "packets": {"accepted": 1200, "rejected": {"crc": 3}}}


def quick_step(index: int, seed: int = 0) -> dict:
    """Keyword arguments of runs.store_step for one deterministic quick-profile step."""
    rng = np.random.default_rng(seed * 1000 + index)
    rate_dps = QUICK_RATES_DPS[index]
    n = SAMPLES_PER_STEP
    codes = np.empty((n, len(CHANNELS)))
    for column, (name, kind, _unit) in enumerate(CHANNELS):
        if name == "gyro_z_440":
            level = ZERO_RATE_LSB + SENSITIVITY_LSB_PER_DPS * rate_dps
        elif name == "gyro_z_2000":
            level = ZERO_RATE_LSB + SENSITIVITY_LSB_PER_DPS / 4.5 * rate_dps
        elif kind == "gyroscope":
            level = ZERO_RATE_LSB + 0.1 * rate_dps  # 2.7 % cross-axis
        else:
            level = 512.0
        codes[:, column] = level + rng.normal(0.0, 2.0, n)
    return {"index": index, "commanded_rate_dps": rate_dps,
            "t_s": np.arange(n) / SAMPLE_RATE_HZ,
            "table_rate_dps": rate_dps + rng.normal(0.0, 0.05, n),
            "codes": np.rint(codes).astype(np.int64)}


@pytest.fixture
def station_name(session_factory) -> str:
    from app.services import stations
    with session_factory() as session:
        stations.create_station(session, "bench-1")
        session.commit()
    return "bench-1"


@pytest.fixture
def completed_run(session_factory, station_name):
    """Factory: a quick-profile run stored step by step and finished; returns its id."""
    from app.services import profiles, runs

    def make(serial: str = "WIMU-0001", kind: str = "calibration", seed: int = 0) -> int:
        with session_factory() as session:
            profiles.sync_profiles(session)
            run = runs.create_run(session, station_name=station_name, device_serial=serial,
                                  profile_name="quick", orientation="+z", radius_m=None,
                                  operator="tester", kind=kind)
            runs.mark_started(session, run.id, quick_header(serial))
            for index in range(len(QUICK_RATES_DPS)):
                runs.store_step(session, run.id, **quick_step(index, seed))
            runs.finish_run(session, run.id, "completed", None)
            session.commit()
            return run.id
    return make
