"""app/services/backup.py and `wimucal backup` / `restore` / `db upgrade` on real SQLite files
(and a PostgreSQL URL, refused with the pg_dump advice): what a backup holds, that a restore
brings it back, and that every refusal leaves what is stored as it was."""
from __future__ import annotations

import json
import sqlite3
import subprocess
import sys

import pytest
from alembic import command

from app.db import (
    DatabaseNotReady,
    alembic_config,
    make_engine,
    make_session_factory,
    schema_revisions,
    upgrade_database,
)
from app.main import create_app
from app.services.backup import BackupError, make_backup, read_manifest, restore_backup
from app.settings import Settings
from tests.fixtures.database import add_user

WIMUCAL = [sys.executable, "-m", "app.cli"]


def sqlite_settings(data_dir) -> Settings:
    return Settings(data_dir=data_dir)


@pytest.fixture
def server_data(tmp_path):
    """A migrated server data dir with two users and one file of the server's own."""
    settings = sqlite_settings(tmp_path / "data")
    upgrade_database(settings.database_url)
    engine = make_engine(settings.database_url)
    with make_session_factory(engine)() as session:
        add_user(session, "ann", "operator")
        add_user(session, "quinn", "qa")
        session.commit()
    engine.dispose()
    (settings.data_dir / "imports").mkdir()
    (settings.data_dir / "imports" / "note.txt").write_text("kept with the database\n")
    return settings


def usernames(settings: Settings) -> list[str]:
    path = settings.database_url.removeprefix("sqlite:///")
    with sqlite3.connect(path) as connection:
        return [r[0] for r in connection.execute("SELECT username FROM users ORDER BY 1")]


def test_a_backup_is_one_checked_file_plus_the_server_files(server_data, tmp_path):
    summary = make_backup(server_data, tmp_path / "backups" / "b1")
    backup = tmp_path / "backups" / "b1"
    assert sorted(p.name for p in backup.iterdir()) == ["backup.json", "files", "wimucal.db"]
    manifest = read_manifest(backup)
    engine = make_engine(server_data.database_url)
    _, head, _ = schema_revisions(engine)
    engine.dispose()
    assert manifest["schema_revision"] == summary.schema_revision == head
    assert manifest["tables"]["users"] == 2 and summary.files == 1
    assert set(manifest["files"]) == {"wimucal.db", "files/imports/note.txt"}
    with sqlite3.connect(backup / "wimucal.db") as copy:
        # Self-contained: a rollback journal, so no -wal file is needed (or made) beside it.
        assert copy.execute("PRAGMA journal_mode").fetchone() == ("delete",)
    assert not list(backup.glob("wimucal.db-*"))
    assert not list((tmp_path / "backups").glob(".*"))  # no staging directory left


def test_restore_into_a_fresh_data_dir_brings_everything_back(server_data, tmp_path):
    make_backup(server_data, tmp_path / "b1")
    fresh = sqlite_settings(tmp_path / "fresh")
    restore_backup(fresh, tmp_path / "b1")
    assert usernames(fresh) == ["ann", "quinn"]
    assert (fresh.data_dir / "imports" / "note.txt").read_text() == "kept with the database\n"
    app = create_app(Settings(data_dir=fresh.data_dir, migrate_on_start=False))
    app.state.engine.dispose()


def test_restore_over_a_database_is_refused_unless_replace_moves_it_aside(server_data,
                                                                          tmp_path):
    make_backup(server_data, tmp_path / "b1")
    other = sqlite_settings(tmp_path / "other")
    upgrade_database(other.database_url)
    before = (other.data_dir / "wimucal.db").read_bytes()
    with pytest.raises(BackupError, match="already holds .*--replace"):
        restore_backup(other, tmp_path / "b1")
    assert (other.data_dir / "wimucal.db").read_bytes() == before
    assert usernames(other) == []

    restore_backup(other, tmp_path / "b1", replace=True)
    assert usernames(other) == ["ann", "quinn"]
    (aside,) = other.data_dir.glob("replaced-*")
    assert (aside / "wimucal.db").read_bytes() == before  # moved, never deleted


def test_a_damaged_backup_is_refused_before_anything_is_written(server_data, tmp_path):
    make_backup(server_data, tmp_path / "b1")
    database = tmp_path / "b1" / "wimucal.db"
    data = bytearray(database.read_bytes())
    data[len(data) // 2] ^= 0xFF
    database.write_bytes(bytes(data))
    fresh = sqlite_settings(tmp_path / "fresh")
    with pytest.raises(BackupError, match="damaged: wimucal.db differs"):
        restore_backup(fresh, tmp_path / "b1")
    assert not fresh.data_dir.exists()


@pytest.mark.parametrize("case, message", [
    ("inside the data dir", "inside the data dir"),
    ("not empty", "not an empty directory"),
    ("no database", "no database at"),
    ("postgresql", "pg_dump and pg_restore"),
])
def test_a_backup_that_cannot_be_made_says_why(server_data, tmp_path, case, message):
    settings, dest = server_data, tmp_path / "b1"
    if case == "inside the data dir":
        dest = server_data.data_dir / "backups" / "b1"
    elif case == "not empty":
        dest.mkdir()
        (dest / "older").write_text("an older backup\n")
    elif case == "no database":
        settings = sqlite_settings(tmp_path / "empty")
    elif case == "postgresql":
        settings = Settings(data_dir=tmp_path, database_url="postgresql+psycopg://u:secret@h/db")
    with pytest.raises(BackupError, match=message) as error:
        make_backup(settings, dest)
    assert "secret" not in str(error.value)
    if case == "not empty":
        assert [p.name for p in dest.iterdir()] == ["older"]


def test_a_copy_failing_the_integrity_check_leaves_no_backup(tmp_path):
    settings = sqlite_settings(tmp_path / "data")
    path = settings.data_dir / "wimucal.db"
    settings.data_dir.mkdir()
    connection = sqlite3.connect(path)
    connection.execute("CREATE TABLE t (x TEXT)")
    connection.executemany("INSERT INTO t VALUES (?)", [(f"row {i:06d}",) for i in range(5000)])
    connection.execute("CREATE INDEX t_x ON t (x)")  # built last: its pages end the file
    connection.commit()
    connection.close()
    # One key of the index altered on disk: the file opens and reads, only the check sees it.
    data = bytearray(path.read_bytes())
    data[data.rfind(b"row 004999") + 9] = ord("X")
    path.write_bytes(bytes(data))
    with pytest.raises(BackupError, match="failed SQLite's integrity check: .*index t_x"):
        make_backup(settings, tmp_path / "b1")
    assert not (tmp_path / "b1").exists() and not list(tmp_path.glob(".b1*"))


def test_db_upgrade_brings_an_old_database_to_head_and_serve_names_it(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", migrate_on_start=False)
    command.upgrade(alembic_config(settings.database_url), "0002_limits")
    with pytest.raises(DatabaseNotReady, match="at schema revision 0002_limits.*"
                                               "`wimucal db upgrade`"):
        create_app(settings)
    done = subprocess.run([*WIMUCAL, "db", "upgrade", "--data-dir", str(settings.data_dir)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "upgraded from schema 0002_limits to" in done.stderr
    app = create_app(settings)
    app.state.engine.dispose()
    again = subprocess.run([*WIMUCAL, "db", "upgrade", "--data-dir", str(settings.data_dir)],
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "already at schema" in again.stderr


def test_a_schema_from_a_newer_wimucal_is_refused_never_downgraded(tmp_path):
    settings = Settings(data_dir=tmp_path / "data")
    upgrade_database(settings.database_url)
    with sqlite3.connect(settings.data_dir / "wimucal.db") as connection:
        connection.execute("UPDATE alembic_version SET version_num = '0099_future'")
    connection.close()
    with pytest.raises(DatabaseNotReady, match="0099_future, which this wimucal .* does not "
                                               "know: a newer wimucal"):
        create_app(settings)
    done = subprocess.run([*WIMUCAL, "db", "upgrade", "--data-dir", str(settings.data_dir)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "a newer wimucal upgraded it" in done.stderr, done.stderr
    engine = make_engine(settings.database_url)
    assert schema_revisions(engine)[0] == "0099_future"
    engine.dispose()


def test_backup_and_restore_commands(server_data, tmp_path):
    made = subprocess.run([*WIMUCAL, "backup", str(tmp_path / "b1"), "--data-dir",
                           str(server_data.data_dir)], capture_output=True, text=True,
                          timeout=120)
    assert made.returncode == 0, made.stderr
    assert f"backed up to {tmp_path / 'b1'}" in made.stderr and "0 runs" in made.stderr
    again = subprocess.run([*WIMUCAL, "backup", str(tmp_path / "b1"), "--data-dir",
                            str(server_data.data_dir)], capture_output=True, text=True,
                           timeout=120)
    assert again.returncode == 2 and again.stderr.startswith("wimucal backup: "), again.stderr
    restored = subprocess.run([*WIMUCAL, "restore", str(tmp_path / "b1"), "--data-dir",
                               str(tmp_path / "fresh")], capture_output=True, text=True,
                              timeout=120)
    assert restored.returncode == 0, restored.stderr
    assert "Start the server." in restored.stderr
    assert json.loads((tmp_path / "b1" / "backup.json").read_text())["tables"]["users"] == 2
    assert usernames(sqlite_settings(tmp_path / "fresh")) == ["ann", "quinn"]
