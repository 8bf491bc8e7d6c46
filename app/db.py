"""Database engine, sessions and migrations: SQLite (embedded default) or PostgreSQL by URL.

Only Alembic migrations create the schema; `prepare_database` upgrades to head on start or
raises `DatabaseNotReady` with a message saying what to do: `wimucal db upgrade` for an
older schema, the newer wimucal (or the backup taken before that upgrade) for a schema this
code does not know. Downgrades are not offered: a migration may drop what cannot come back.
"""
from __future__ import annotations

import fcntl
import functools
import os
from pathlib import Path
from typing import IO

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from alembic.util.exc import CommandError
from sqlalchemy import Engine, create_engine, event
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

PROJECT_ROOT = Path(__file__).resolve().parent.parent
# SQLite waits this long for another writer's lock instead of failing at once ("database is
# locked"): many agents store steps concurrently.
SQLITE_BUSY_TIMEOUT_MS = 30_000


class DatabaseNotReady(RuntimeError):
    """The database cannot be used: unreachable, or not at the code's schema revision."""


def _sqlite_pragmas(dbapi_connection, _record) -> None:
    # WAL lets readers (pages, export) run while a step is being written; SQLite leaves
    # foreign keys off unless every connection asks for them.
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
    cursor.close()


def sqlite_path(database_url: str) -> Path | None:
    """The file of a SQLite URL (None for PostgreSQL or an in-memory database)."""
    if not database_url.startswith("sqlite"):
        return None
    path = database_url.split("///", 1)[-1]
    return Path(path) if path and path != ":memory:" else None


def hold_sqlite_for_one_server(database_url: str) -> IO[str] | None:
    """For a SQLite database: lock it for this server process (held while the returned file
    is open) or raise DatabaseNotReady naming the process that has it. The live feed and the
    agents' connections live in one process; replicas need PostgreSQL (docs/deploy.md)."""
    path = sqlite_path(database_url)
    if path is None:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = (path.parent / f"{path.name}.server-lock").open("a+")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.seek(0)
        holder = lock.read().strip() or "unknown"
        lock.close()
        raise DatabaseNotReady(
            f"another wimucal serve (pid {holder}) is serving the SQLite database {path}: "
            "SQLite serves one server process. Stop that one, or run several replicas on "
            "PostgreSQL (WIMUCAL_DATABASE_URL=postgresql+psycopg://...; docs/deploy.md, "
            "Replicas).") from None
    lock.seek(0)
    lock.truncate()
    lock.write(f"{os.getpid()}\n")
    lock.flush()
    return lock


def make_engine(database_url: str) -> Engine:
    if database_url.startswith("sqlite"):
        path = database_url.split("///", 1)[-1]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(database_url, connect_args={"check_same_thread": False})
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    return create_engine(database_url, pool_pre_ping=True, pool_size=10, max_overflow=20)


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(bind=engine, expire_on_commit=False)


def alembic_config(database_url: str) -> Config:
    config = Config(str(PROJECT_ROOT / "alembic.ini"))
    config.set_main_option("script_location", str(PROJECT_ROOT / "migrations"))
    # ConfigParser treats % as interpolation; URLs may carry %-escaped passwords.
    config.set_main_option("sqlalchemy.url", database_url.replace("%", "%%"))
    return config


def upgrade_database(database_url: str) -> None:
    command.upgrade(alembic_config(database_url), "head")


@functools.cache
def _migration_scripts() -> ScriptDirectory:
    """migrations/ as Alembic reads it, once per process: reading it compiles every script
    (~50 ms), and the scripts a running process has do not change under it."""
    return ScriptDirectory.from_config(alembic_config(""))


def schema_revisions(engine: Engine) -> tuple[str | None, str, bool]:
    """(the database's revision or None when empty, the code's head, whether the code knows
    the database's revision: False for a schema a newer wimucal wrote)."""
    script = _migration_scripts()
    with engine.connect() as connection:
        current = MigrationContext.configure(connection).get_current_revision()
    try:
        known = current is None or script.get_revision(current) is not None
    except CommandError:
        known = False
    return current, script.get_current_head() or "", known


def readiness_problem(engine: Engine, head: str) -> str | None:
    """Why the server cannot serve now (database unreachable, schema not at `head`), or None.

    One short query (the schema's revision), no migration scripts read: cheap enough for a
    load balancer's probe every few seconds."""
    try:
        with engine.connect() as connection:
            current = MigrationContext.configure(connection).get_current_revision()
    except SQLAlchemyError as exc:
        return f"database unreachable: {exc.__class__.__name__}"
    if current != head:
        return f"database schema is at {current or '(empty)'}, this server needs {head}"
    return None


def _newer_schema(safe_url: str, current: str | None, head: str) -> DatabaseNotReady:
    return DatabaseNotReady(
        f"the database {safe_url} is at schema revision {current}, which this wimucal (schema "
        f"{head}) does not know: a newer wimucal upgraded it. Run that version, or restore "
        "the backup taken before the upgrade (docs/deploy.md, Upgrades).")


def prepare_database(engine: Engine, database_url: str, *, migrate: bool) -> None:
    """Bring the schema to head (migrate=True) or check it is there; raise DatabaseNotReady."""
    safe_url = engine.url.render_as_string(hide_password=True)
    try:
        current, head, known = schema_revisions(engine)
        if not known:
            raise _newer_schema(safe_url, current, head)
        if migrate and current != head:
            upgrade_database(database_url)
            current, head, known = schema_revisions(engine)
    except SQLAlchemyError as exc:
        raise DatabaseNotReady(f"cannot use the database {safe_url}: {exc.__class__.__name__}: "
                               f"{exc}. Check WIMUCAL_DATABASE_URL and that the server "
                               "is running.") from exc
    if current != head:
        raise DatabaseNotReady(
            f"the database {safe_url} is at schema revision {current or '(empty)'}, the code "
            f"needs {head}. Back it up (`wimucal backup DEST`, or pg_dump), then upgrade it "
            "with `wimucal db upgrade` (same WIMUCAL_DATABASE_URL or --database-url), or "
            "start with WIMUCAL_MIGRATE_ON_START=true (docs/deploy.md, Upgrades).")
