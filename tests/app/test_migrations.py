"""Only Alembic creates the schema: head matches the models, downgrade works, and the server
refuses an out-of-date database with a message."""
from __future__ import annotations

import subprocess
import sys

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from app.db import DatabaseNotReady, alembic_config, make_engine, prepare_database
from app.main import create_app
from app.models import Base
from app.settings import Settings


def test_head_matches_the_models(engine):
    with engine.connect() as connection:
        diff = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    # Tables of other modules' models (e.g. acceptance limits) are not in app.models' view
    # unless imported; only differences in our tables count.
    ours = set(Base.metadata.tables)
    assert [d for d in diff if d[0] != "remove_table" or d[1].name in ours] == []


def test_downgrade_to_base_and_up_again(database_url, engine):
    config = alembic_config(database_url)
    command.downgrade(config, "base")
    command.upgrade(config, "head")
    prepare_database(engine, database_url, migrate=False)


def test_server_refuses_an_unmigrated_database(empty_database_url, tmp_path):
    settings = Settings(database_url=empty_database_url, data_dir=tmp_path, migrate_on_start=False)
    with pytest.raises(DatabaseNotReady, match="schema revision .empty.*needs"):
        create_app(settings)


def test_server_migrates_on_start(empty_database_url, tmp_path):
    app = create_app(Settings(database_url=empty_database_url, data_dir=tmp_path))
    engine = make_engine(empty_database_url)
    prepare_database(engine, empty_database_url, migrate=False)
    engine.dispose()
    app.state.engine.dispose()


def test_serve_refuses_an_unreachable_database_with_a_message(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "serve", "--database-url",
         "postgresql+psycopg://nobody@127.0.0.1:1/none", "--data-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "cannot use the database" in result.stderr and "WIMUCAL_DATABASE_URL" in result.stderr
