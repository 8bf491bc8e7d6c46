"""The server fixtures of tests/app (both databases, logged-in clients), shared here, plus
`live_server`: the same app served by a real uvicorn on a loopback port, for clients that
speak raw HTTP or websockets, and `admin_login`: an admin session's cookie and CSRF token."""
from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass

import pytest
import uvicorn

from app.auth import csrf, sessions
from tests.app.conftest import (add_user, app, client, client_as,  # noqa: F401
                                completed_run, database_url, engine, session_factory,
                                settings, station_name)

SERVER_START_TIMEOUT_S = 10.0


@pytest.fixture
def live_server(app):
    """Base URL ("http://127.0.0.1:PORT") of `app` under uvicorn, stopped afterwards."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [listener]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.01)
    yield f"http://127.0.0.1:{listener.getsockname()[1]}"
    server.should_exit = True
    thread.join(SERVER_START_TIMEOUT_S)
    listener.close()


@dataclass(frozen=True)
class Login:
    username: str
    cookie: str
    csrf_token: str

    @property
    def cookies(self) -> dict[str, str]:
        return {sessions.SESSION_COOKIE: self.cookie}

    @property
    def headers(self) -> dict[str, str]:
        return {csrf.CSRF_HEADER: self.csrf_token}


@pytest.fixture
def admin_login(app, session_factory) -> Login:
    # A name no fuzzer will generate, so a fuzzed PATCH /users/{username} cannot end it.
    username = "fuzz-admin-7f3c91"
    with session_factory() as session:
        user = add_user(session, username, "admin")
        cookie = sessions.start_session(session, user, app.state.settings)
        session.commit()
    return Login(username, cookie, csrf.token_for(app.state.settings.secret_key, cookie))
