"""Consistent copies of the embedded SQLite server while it runs, and their restore.

`make_backup(settings, DEST)` writes a new directory:

    DEST/backup.json   format "wimucal-backup/1", when, which software and schema revision,
                       row counts per table, and every file's size and SHA-256
    DEST/wimucal.db    the database: one self-contained file (rollback journal, not WAL)
    DEST/files/...     the server's other files in its data dir, by their relative paths

The database is copied with SQLite's online backup API in one step, inside one read
transaction: in WAL mode the server's writers go on meanwhile, and the copy holds exactly
what was committed when the step began (every step and calibration acked before the backup,
as the server acks only after its commit). The copy passes `PRAGMA integrity_check` before it
is kept. Everything is written under a hidden sibling of DEST and renamed into place last, so a
failed backup leaves no DEST that looks complete.

`restore_backup(settings, SRC)` checks every file against backup.json first, then puts the
database and files in place (each via a temporary name and a rename). It refuses a data dir
that already holds a database, unless `replace`: then what was there is moved aside into
DATA_DIR/replaced-<time>/, never deleted. The server must be stopped for a restore.

PostgreSQL is backed up with its own tools (pg_dump / pg_restore, docs/deploy.md); both
functions refuse a PostgreSQL URL saying so. Errors are `BackupError` with a message.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import sqlite3
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy.engine import make_url

from app.contracts.version import software_version
from app.settings import Settings

FORMAT = "wimucal-backup/1"
MANIFEST = "backup.json"
DATABASE_FILE = "wimucal.db"
FILES_DIR = "files"
# SQLite's companions of a database file: part of the database, never copied on their own.
_SQLITE_SUFFIXES = ("-wal", "-shm", "-journal")
# How long the backup's read waits for a writer's lock (a WAL checkpoint) before failing.
_BUSY_TIMEOUT_S = 30.0
_CHUNK_BYTES = 1 << 20


class BackupError(Exception):
    """A backup or restore that cannot be done; the message says why and what to do."""


@dataclass(frozen=True)
class BackupSummary:
    path: Path
    schema_revision: str | None
    tables: dict[str, int]     # table -> rows
    files: int                 # server files besides the database
    database_bytes: int


def sqlite_path(settings: Settings, action: str) -> Path:
    """The SQLite database file of `settings`; BackupError for PostgreSQL."""
    if not settings.is_sqlite:
        raise BackupError(
            f"{action} works on the embedded SQLite database; this server uses PostgreSQL "
            f"({make_url(settings.database_url).render_as_string(hide_password=True)}): use "
            "pg_dump and pg_restore (docs/deploy.md, Backup and restore)")
    database = make_url(settings.database_url).database
    if not database or database == ":memory:":
        raise BackupError(f"{action}: the database URL names no file")
    return Path(database)


# -- backup ----------------------------------------------------------------------------------

def make_backup(settings: Settings, dest: Path) -> BackupSummary:
    source = sqlite_path(settings, "wimucal backup")
    if not source.is_file():
        raise BackupError(f"no database at {source}: check --data-dir / WIMUCAL_DATA_DIR")
    dest = dest.absolute()
    data_dir = source.parent.resolve()
    if dest.resolve() == data_dir or data_dir in dest.resolve().parents:
        raise BackupError(f"{dest} is inside the data dir {data_dir}: a backup must live "
                          "elsewhere (another disk, ideally)")
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
        raise BackupError(f"{dest} already exists and is not an empty directory: give a new "
                          "one, e.g. /var/backups/wimucal/$(date +%F-%H%M)")
    staging = dest.parent / f".{dest.name}.partial-{os.getpid()}"
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging.mkdir()
    try:
        revision, tables = _copy_database(source, staging / DATABASE_FILE)
        files = {DATABASE_FILE: _file_entry(staging / DATABASE_FILE)}
        for relative in _server_files(data_dir, source.name):
            target = staging / FILES_DIR / relative
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(data_dir / relative, target)
            files[f"{FILES_DIR}/{relative.as_posix()}"] = _file_entry(target)
        manifest = {"format": FORMAT,
                    "created_at": datetime.now(UTC).isoformat(timespec="seconds"),
                    "software_version": software_version(), "schema_revision": revision,
                    "source": str(source), "tables": tables, "files": files}
        _write_durably(staging / MANIFEST, json.dumps(manifest, indent=2) + "\n")
        _fsync_tree(staging)
        if dest.exists():
            dest.rmdir()  # the empty directory it was given
        os.replace(staging, dest)
        _fsync_dir(dest.parent)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return BackupSummary(dest, revision, tables, len(files) - 1,
                         files[DATABASE_FILE]["bytes"])


def _copy_database(source: Path, target: Path) -> tuple[str | None, dict[str, int]]:
    """SQLite's online backup of `source` into `target`; (schema revision, rows per table)."""
    try:
        # mode=rw: a missing file is an error, never a new empty database.
        src = sqlite3.connect(f"file:{source}?mode=rw", uri=True, timeout=_BUSY_TIMEOUT_S)
    except sqlite3.Error as exc:
        raise BackupError(f"cannot open the database {source}: {exc}") from exc
    dst = sqlite3.connect(target)
    try:
        src.backup(dst)  # pages=-1: every page in one step, one consistent snapshot
        dst.execute("PRAGMA journal_mode=DELETE")  # one file, no -wal beside it
        check = dst.execute("PRAGMA integrity_check").fetchall()
        if check != [("ok",)]:
            raise BackupError(f"the copy of {source} failed SQLite's integrity check: "
                              f"{check[:5]}; the source may be damaged, nothing was kept")
        return _schema_revision(dst), _row_counts(dst)
    except sqlite3.Error as exc:
        raise BackupError(f"backing up {source} failed: {exc}") from exc
    finally:
        dst.close()
        src.close()


def _schema_revision(connection: sqlite3.Connection) -> str | None:
    try:
        row = connection.execute("SELECT version_num FROM alembic_version").fetchone()
    except sqlite3.OperationalError:
        return None  # never migrated
    return row[0] if row else None


def _row_counts(connection: sqlite3.Connection) -> dict[str, int]:
    names = [row[0] for row in connection.execute(
        "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' "
        "ORDER BY name")]
    return {name: connection.execute(f'SELECT count(*) FROM "{name}"').fetchone()[0]
            for name in names}


def _server_files(data_dir: Path, database_name: str) -> list[Path]:
    """Regular files under data_dir, relative, but the database and its companions."""
    skip = {database_name, *(database_name + suffix for suffix in _SQLITE_SUFFIXES)}
    return sorted(path.relative_to(data_dir) for path in data_dir.rglob("*")
                  if path.is_file() and not path.is_symlink()
                  and path.relative_to(data_dir).as_posix() not in skip)


# -- restore ---------------------------------------------------------------------------------

def restore_backup(settings: Settings, source: Path, *, replace: bool = False) -> BackupSummary:
    target = sqlite_path(settings, "wimucal restore")
    manifest = read_manifest(source)
    data_dir = target.parent
    placements = [(source / DATABASE_FILE, target)] + [
        (source / name, data_dir / name.removeprefix(f"{FILES_DIR}/"))
        for name in manifest["files"] if name != DATABASE_FILE]
    present = [path for path in [target.with_name(target.name + s) for s in _SQLITE_SUFFIXES]
               + [destination for _, destination in placements] if path.exists()]
    if present and not replace:
        raise BackupError(
            f"the data dir {data_dir} already holds {', '.join(str(p) for p in present[:4])}: "
            "restore into an empty data dir, or stop the server and pass --replace to move "
            "what is there aside (into DATA_DIR/replaced-<time>/)")
    data_dir.mkdir(parents=True, exist_ok=True)
    if present:
        aside = data_dir / f"replaced-{datetime.now(UTC):%Y%m%dT%H%M%SZ}"
        for path in present:
            moved = aside / path.relative_to(data_dir)
            moved.parent.mkdir(parents=True, exist_ok=True)
            os.replace(path, moved)
    for origin, destination in placements:
        destination.parent.mkdir(parents=True, exist_ok=True)
        partial = destination.with_name(f".{destination.name}.restoring")
        shutil.copy2(origin, partial)
        _fsync_file(partial)
        os.replace(partial, destination)
        _fsync_dir(destination.parent)
    return BackupSummary(source, manifest["schema_revision"], manifest["tables"],
                         len(placements) - 1, manifest["files"][DATABASE_FILE]["bytes"])


def read_manifest(source: Path) -> dict:
    """backup.json of the backup at `source`, every file it lists checked against it."""
    try:
        manifest = json.loads((source / MANIFEST).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BackupError(f"{source} is not a wimucal backup: no {MANIFEST} "
                          "(expected a directory written by `wimucal backup`)") from None
    except (OSError, ValueError) as exc:
        raise BackupError(f"{source / MANIFEST} cannot be read: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise BackupError(f"{source / MANIFEST}: format is not {FORMAT!r}")
    files = manifest.get("files")
    if not isinstance(files, dict) or DATABASE_FILE not in files:
        raise BackupError(f"{source / MANIFEST} lists no {DATABASE_FILE}")
    for name, expected in files.items():
        path = source / name
        if ".." in Path(name).parts or Path(name).is_absolute():
            raise BackupError(f"{source / MANIFEST} names a file outside the backup: {name!r}")
        if not path.is_file():
            raise BackupError(f"backup {source} is incomplete: {name} is missing")
        if _file_entry(path) != expected:
            raise BackupError(f"backup {source} is damaged: {name} differs from its size or "
                              f"SHA-256 in {MANIFEST}")
    return manifest


# -- files -----------------------------------------------------------------------------------

def _file_entry(path: Path) -> dict:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK_BYTES):
            digest.update(chunk)
    return {"bytes": path.stat().st_size, "sha256": digest.hexdigest()}


def _write_durably(path: Path, text: str) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_tree(root: Path) -> None:
    for path in sorted(root.rglob("*"), reverse=True):
        (_fsync_dir if path.is_dir() else _fsync_file)(path)
    _fsync_dir(root)
