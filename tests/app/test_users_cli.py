"""`wimucal user add`, `station add|revoke`, `token create|revoke` against a real database."""
from __future__ import annotations

import io

import pytest
from sqlalchemy import select

from app.cli import main
from app.models import AuditEvent
from app.services import stations, tokens, users

PASSWORD = "a long enough password"


@pytest.fixture
def wimucal(database_url, engine, tmp_path, capsys):
    """Runs `wimucal ...` in-process on the test database; returns (rc, stdout, stderr)."""
    def run(*argv: str):
        rc = main([*argv, "--database-url", database_url, "--data-dir", str(tmp_path)])
        out, err = capsys.readouterr()
        return rc, out, err
    return run


def test_user_add_reads_the_password_from_stdin(wimucal, session_factory, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO(PASSWORD + "\n"))
    rc, out, err = wimucal("user", "add", "Kim", "--role", "qa", "--password-stdin")
    assert (rc, out) == (0, "") and "user 'kim' added with role qa" in err
    with session_factory() as session:
        assert users.authenticate(session, "kim", PASSWORD).role == "qa"
        assert session.scalar(select(AuditEvent.actor).where(
            AuditEvent.action == "user-add")) == "cli"


def test_user_add_refuses_a_short_password_and_a_taken_name(wimucal, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO("short\n"))
    rc, _, err = wimucal("user", "add", "kim", "--role", "qa", "--password-stdin")
    assert rc == 2 and "expected 12 to 1024 characters" in err
    for expected_rc in (0, 2):
        monkeypatch.setattr("sys.stdin", io.StringIO(PASSWORD + "\n"))
        rc, _, err = wimucal("user", "add", "kim", "--role", "admin", "--password-stdin")
        assert rc == expected_rc
    assert "already exists" in err


def test_station_add_prints_its_token_once_and_revoke_ends_it(wimucal, session_factory):
    rc, out, err = wimucal("station", "add", "lab-2")
    token = out.strip()
    assert rc == 0 and len(token) >= 32 and "shown only this once" in err
    with session_factory() as session:
        assert stations.authenticate(session, token).name == "lab-2"
    assert wimucal("station", "revoke", "lab-2")[0] == 0
    with session_factory() as session:
        assert stations.authenticate(session, token) is None


def test_token_create_prints_an_export_token_and_revoke_ends_it(wimucal, session_factory):
    rc, out, _ = wimucal("token", "create", "production")
    plaintext = out.strip()
    assert rc == 0 and plaintext.startswith(tokens.TOKEN_PREFIX)
    with session_factory() as session:
        token = tokens.authenticate(session, plaintext)
        assert (token.name, token.scope, token.created_by) == ("production", "export", "cli")
    rc, _, err = wimucal("token", "revoke", "nothing")
    assert rc == 2 and "no API token named 'nothing'" in err
    assert wimucal("token", "revoke", "production")[0] == 0
    with session_factory() as session:
        assert tokens.authenticate(session, plaintext) is None


def test_an_unknown_role_is_refused_by_the_parser(wimucal):
    with pytest.raises(SystemExit) as exit_info:
        wimucal("user", "add", "kim", "--role", "boss")
    assert exit_info.value.code == 2
