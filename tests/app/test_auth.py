"""Login, sessions, CSRF, roles and API tokens against the real app (SQLite and PostgreSQL)."""
from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from app.auth import passwords
from app.auth.sessions import SESSION_COOKIE
from app.main import create_app
from app.services import tokens, users
from app.services.demo_credentials import provision_demo_credentials
from app.settings import Settings

PASSWORD = "a long enough password"
HTML = {"Accept": "text/html"}


@pytest.fixture
def ann(session_factory) -> str:
    """A QA user with a really hashed password."""
    with session_factory() as session:
        users.create_user(session, "Ann", "qa", PASSWORD)
        session.commit()
    return "ann"


@pytest.fixture
def export_token(session_factory) -> str:
    with session_factory() as session:
        _, plaintext = tokens.create_token(session, "prod", "export", "test")
        session.commit()
    return plaintext


def _login(client, username, password, **extra):
    return client.post("/login", data={"username": username, "password": password, **extra},
                       headers=HTML, follow_redirects=False)


def test_login_sets_the_cookie_and_logout_ends_the_session(client, ann):
    response = _login(client, "ANN", PASSWORD, next="/runs/7")
    assert response.status_code == 303 and response.headers["location"] == "/runs/7"
    cookie = response.headers["set-cookie"]
    assert f"{SESSION_COOKIE}=" in cookie and "HttpOnly" in cookie and "SameSite=lax" in cookie
    assert "Secure" not in cookie  # development: plain http://127.0.0.1 must work
    me = client.get("/api/v1/me").json()
    assert (me["username"], me["role"]) == ("ann", "qa")
    old_cookie = client.cookies[SESSION_COOKIE]
    out = client.post("/logout", data={"csrf_token": me["csrf_token"]}, follow_redirects=False)
    assert out.status_code == 303 and out.headers["location"] == "/login"
    client.cookies.set(SESSION_COOKIE, old_cookie)  # a copied cookie is dead too
    refused = client.get("/api/v1/me")
    assert refused.status_code == 401 and "session has ended" in refused.json()["detail"]
    assert refused.headers["www-authenticate"].startswith("Cookie realm=")


def test_login_never_redirects_off_site(client, ann):
    for target in ("//evil.example/x", "https://evil.example/", "runs"):
        assert _login(client, "ann", PASSWORD, next=target).headers["location"] == "/"


def test_script_login_gets_json_with_the_csrf_token(client, ann):
    response = client.post("/login", data={"username": "ann", "password": PASSWORD})
    assert response.status_code == 200
    assert response.json()["csrf_token"] == client.get("/api/v1/me").json()["csrf_token"]


def test_five_wrong_passwords_lock_the_account(client, ann):
    for _ in range(users.LOCKOUT_FAILURES):
        wrong = _login(client, "ann", "not the password at all")
        assert wrong.status_code == 401 and "wrong username or password" in wrong.text
        assert wrong.headers["www-authenticate"].startswith("Cookie")
    locked = _login(client, "ann", PASSWORD)
    assert locked.status_code == 401 and "locked until" in locked.text
    assert SESSION_COOKIE not in client.cookies


def test_unknown_user_is_refused_like_a_wrong_password(client):
    response = client.post("/login", data={"username": "nobody", "password": PASSWORD})
    assert response.status_code == 401
    assert response.json() == {"detail": "wrong username or password"}


def test_the_unknown_user_hash_has_the_hasher_parameters():
    # else a miss would cost a different time from a wrong password, and tell usernames apart
    assert not passwords.needs_rehash(passwords._DUMMY_HASH)
    assert not passwords.verify_password(None, "no user has this password")


def test_production_marks_the_cookie_secure_and_refuses_weak_secrets(database_url, tmp_path,
                                                                      session_factory, ann):
    for key in (None, "short"):
        with pytest.raises(ValidationError, match="WIMUCAL_SECRET_KEY"):
            Settings(environment="production", **({"secret_key": key} if key else {}))
    settings = Settings(environment="production", secret_key="k" * 43,
                        database_url=database_url, data_dir=tmp_path)
    app = create_app(settings)
    with TestClient(app) as client:
        assert "Secure" in _login(client, "ann", PASSWORD).headers["set-cookie"]
    app.state.engine.dispose()


# (method, path, body, role, expected status). 404 or 409 means the request got past the
# checks to the service (the ids do not exist); 403 names the role needed.
ROLE_CASES = [
    ("POST", "/api/v1/runs", {"station": "x", "device_serial": "W1", "profile": "quick",
                              "orientation": "+z"}, "qa", 403),
    ("POST", "/api/v1/runs", {"station": "x", "device_serial": "W1", "profile": "quick",
                              "orientation": "+z"}, "operator", 404),
    ("POST", "/api/v1/runs/999/abort", None, "qa", 403),
    ("POST", "/api/v1/runs/999/abort", None, "operator", 404),
    ("POST", "/api/v1/runs/999/abort", None, "admin", 404),
    ("POST", "/api/v1/calibrations/999/reviews", {"state": "approved"}, "operator", 403),
    ("POST", "/api/v1/calibrations/999/reviews", {"state": "approved"}, "qa", 404),
    ("POST", "/api/v1/runs/999/calibrations", {"method": "robust"}, "operator", 403),
    ("POST", "/api/v1/runs/999/calibrations", {"method": "robust"}, "admin", 404),
    ("POST", "/api/v1/users", {"username": "x", "role": "qa", "password": PASSWORD}, "qa", 403),
    ("POST", "/api/v1/tokens/nope/revoke", None, "operator", 403),
    ("POST", "/api/v1/tokens/nope/revoke", None, "admin", 404),
    ("GET", "/api/v1/audit", None, "qa", 403),
    ("GET", "/api/v1/audit", None, "admin", 200),
    ("GET", "/api/v1/runs", None, "operator", 200),
    ("GET", "/api/v1/export/calibrations", None, "operator", 200),
]


@pytest.mark.parametrize("method, path, body, role, status", ROLE_CASES)
def test_roles(client_as, method, path, body, role, status):
    response = client_as(role).request(method, path, json=body)
    assert response.status_code == status, response.text
    if status == 403:
        assert "role (or admin)" in response.json()["detail"]


@pytest.mark.parametrize("method, path", sorted({(m, p) for m, p, *_ in ROLE_CASES}))
def test_nothing_without_a_login_or_token(client, method, path):
    response = client.request(method, path, json={})
    assert response.status_code == 401
    assert "realm=\"wimucal\"" in response.headers["www-authenticate"]


def test_csrf_token_is_required_on_writes_made_with_the_cookie(client_as):
    client = client_as("operator")
    token = client.headers.pop("X-CSRF-Token")
    assert client.get("/api/v1/runs").status_code == 200  # reads need none
    for headers in ({}, {"X-CSRF-Token": "forged"}):
        refused = client.post("/api/v1/runs/999/abort", headers=headers)
        assert refused.status_code == 403 and "CSRF token" in refused.json()["detail"]
    assert client.post("/api/v1/runs/999/abort",
                       headers={"X-CSRF-Token": token}).status_code == 404
    # A plain form sends it as a field instead of a header.
    assert client.post("/logout", data={"csrf_token": token},
                       follow_redirects=False).status_code == 303


def test_api_tokens_read_but_never_write(client, export_token, session_factory):
    client.headers["Authorization"] = f"Bearer {export_token}"
    assert client.get("/api/v1/runs").status_code == 200
    assert client.get("/api/v1/export/calibrations").status_code == 200
    write = client.post("/api/v1/runs/1/abort")
    assert write.status_code == 403 and "read-only" in write.json()["detail"]
    assert client.get("/api/v1/audit").status_code == 403
    with session_factory() as session:
        tokens.revoke_token(session, "prod")
        session.commit()
    revoked = client.get("/api/v1/runs")
    assert revoked.status_code == 401 and 'error="invalid_token"' in \
        revoked.headers["www-authenticate"]


def test_audit_names_the_real_user_and_token(client_as, completed_run, export_token):
    operator, qa, admin = client_as("operator", "olga"), client_as("qa", "kim"), client_as("admin")
    run_id = completed_run()
    operator.post("/api/v1/runs", json={"station": "bench-1", "device_serial": "W9",
                                        "profile": "quick", "orientation": "+z"})  # offline
    calibration = qa.get(f"/api/v1/runs/{run_id}/calibrations").json()[0]["id"]
    qa.post(f"/api/v1/calibrations/{calibration}/reviews", json={"state": "approved"})
    qa.post(f"/api/v1/runs/{run_id}/calibrations", json={"method": "robust"})
    operator.headers["Authorization"] = f"Bearer {export_token}"  # bearer wins on reads
    operator.get("/api/v1/export/calibrations")
    events = admin.get("/api/v1/audit", params={"limit": 4}).json()
    assert [(e["actor"], e["action"]) for e in events] == [
        ("token:prod", "export"), ("kim", "reanalyse"), ("kim", "review"), ("olga", "start")]
    assert events[2]["subject"] == f"calibration:{calibration}"
    assert [e["action"] for e in admin.get("/api/v1/audit",
                                           params={"actor": "kim"}).json()] == \
        ["reanalyse", "review"]


def test_admin_manages_users_tokens_and_stations(client_as, client):
    admin = client_as("admin")
    created = admin.post("/api/v1/users", json={"username": "Bob", "role": "operator",
                                                "password": PASSWORD})
    assert created.status_code == 201 and created.json()["username"] == "bob"
    assert admin.post("/api/v1/users", json={"username": "bob", "role": "qa",
                                             "password": PASSWORD}).status_code == 409
    assert _login(client, "bob", PASSWORD).status_code == 303
    assert admin.patch("/api/v1/users/bob", json={"disabled": True}).status_code == 200
    assert client.get("/api/v1/me").status_code == 401  # disabling ended the session
    token = admin.post("/api/v1/tokens", json={"name": "etl"}).json()
    assert token["token"].startswith("wmc_") and token["scope"] == "export"
    assert "token" not in admin.get("/api/v1/tokens").json()[0]
    station = admin.post("/api/v1/stations", json={"name": "lab-9"}).json()
    assert station["name"] == "lab-9" and len(station["token"]) >= 32
    assert admin.post("/api/v1/stations/lab-9/revoke").json()["revoked"] is True
    assert {e["action"] for e in admin.get("/api/v1/audit").json()} >= {
        "user-add", "user-update", "token-create", "station-add", "station-revoke", "login"}


def test_a_page_without_login_redirects_to_the_form(client):
    page = client.post("/logout", headers=HTML, follow_redirects=False)
    assert page.status_code == 303 and page.headers["location"] == "/login?next=%2Flogout"
    htmx = client.post("/logout", headers={"HX-Request": "true"})
    assert htmx.headers["hx-redirect"] == "/login?next=%2Flogout"
    assert client.get("/login").status_code == 200
    assert client.get("/api/v1/me", headers=HTML).status_code == 401  # the API keeps its 401


def test_demo_credentials_log_in_and_replace_the_previous_ones(client, session_factory):
    with session_factory() as session:
        first = provision_demo_credentials(session)
        session.commit()
    with session_factory() as session:
        username, password, token = provision_demo_credentials(session)
        session.commit()
    assert username == "demo" and password != first[1] and token != first[2]
    assert client.get("/api/v1/runs", headers={"Authorization": f"Bearer {token}"}
                      ).status_code == 200
    assert client.get("/api/v1/runs", headers={"Authorization": f"Bearer {first[2]}"}
                      ).status_code == 401
    assert _login(client, username, first[1]).status_code == 401
    assert _login(client, username, password).status_code == 303
    assert client.get("/api/v1/me").json()["role"] == "admin"
