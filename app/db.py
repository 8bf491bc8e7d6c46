"""Database engine, sessions and migrations: SQLite (embedded default) or PostgreSQL by URL.

Only Alembic migrations create the schema; `prepare_database` upgrades to head on start or
raises `DatabaseNotReady` with a message saying what to do.
"""
from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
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


def _revisions(engine: Engine, database_url: str) -> tuple[str | None, str | None]:
    head = ScriptDirectory.from_config(alembic_config(database_url)).get_current_head()
    with engine.connect() as connection:
        current = MigrationContext.configure(connection).get_current_revision()
    return current, head


def prepare_database(engine: Engine, database_url: str, *, migrate: bool) -> None:
    """Bring the schema to head (migrate=True) or check it is there; raise DatabaseNotReady."""
    safe_url = engine.url.render_as_string(hide_password=True)
    try:
        if migrate:
            upgrade_database(database_url)
        current, head = _revisions(engine, database_url)
    except SQLAlchemyError as exc:
        raise DatabaseNotReady(f"cannot use the database {safe_url}: {exc.__class__.__name__}: "
                               f"{exc}. Check WIMUCAL_DATABASE_URL and that the server "
                               "is running.") from exc
    if current != head:
        raise DatabaseNotReady(
            f"the database {safe_url} is at schema revision {current or '(empty)'}, the code "
            f"needs {head}. Upgrade it with `WIMUCAL_DATABASE_URL=... alembic upgrade head` "
            "or start with WIMUCAL_MIGRATE_ON_START=true.")
