"""/healthz and /readyz: unauthenticated; /readyz says 503 with the reason when the database
is not at the code's schema revision."""
from __future__ import annotations

from sqlalchemy import text


def test_both_probes_answer_without_a_login(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json() == {"status": "ok"}


def test_readyz_is_503_naming_the_schema_when_the_database_is_behind(client, engine):
    with engine.begin() as connection:  # as if an older wimucal's schema were restored
        head = connection.execute(text("SELECT version_num FROM alembic_version")).scalar_one()
        connection.execute(text("UPDATE alembic_version SET version_num = '0004_quality'"))
    try:
        ready = client.get("/readyz")
        assert ready.status_code == 503
        assert ready.json() == {"status": "not ready", "reason": "database schema is at "
                                f"0004_quality, this server needs {head}"}
        assert client.get("/healthz").status_code == 200  # alive, just not ready
    finally:
        with engine.begin() as connection:
            connection.execute(text("UPDATE alembic_version SET version_num = :head"),
                               {"head": head})
