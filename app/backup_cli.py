"""`wimucal backup DEST` and `wimucal restore SRC`: run on the server, as the service user,
against the database the server uses (WIMUCAL_* settings, or --data-dir / --database-url).

A backup runs while the server serves and the agents stream (app/services/backup.py says
why the copy is consistent); a restore needs the server stopped. Exit status 0, or 2 with the
reason on stderr.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import SimpleNamespace

from pydantic import ValidationError

from app.cli_settings import add_database_arguments, database_settings
from app.db import make_engine, schema_revisions
from app.services.backup import BackupError, BackupSummary, make_backup, restore_backup


def _contents(summary: BackupSummary) -> str:
    tables = summary.tables
    return (f"schema {summary.schema_revision or '(empty)'}; {tables.get('runs', 0)} runs, "
            f"{tables.get('steps', 0)} steps, {tables.get('calibrations', 0)} calibrations; "
            f"database {summary.database_bytes} bytes, {summary.files} other files")


def _backup_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dest", type=Path, help="a new (or empty) directory for the backup, "
                        "outside the data dir")
    add_database_arguments(parser)


def _backup(args: argparse.Namespace) -> str:
    summary = make_backup(database_settings(args), args.dest)
    return f"backed up to {summary.path}: {_contents(summary)}"


def _restore_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path, help="a directory written by `wimucal backup`")
    parser.add_argument("--replace", action="store_true",
                        help="move a database already in the data dir aside (into "
                             "DATA_DIR/replaced-<time>/) instead of refusing")
    add_database_arguments(parser)


def _restore(args: argparse.Namespace) -> str:
    settings = database_settings(args)
    summary = restore_backup(settings, args.source, replace=args.replace)
    engine = make_engine(settings.database_url)
    try:
        current, head, known = schema_revisions(engine)
    finally:
        engine.dispose()
    if not known:
        after = (f" Its schema {current} is newer than this wimucal's ({head}): run the "
                 "wimucal that took it.")
    elif current != head:
        after = (f" Its schema {current or '(empty)'} is older than this wimucal's ({head}): "
                 "`wimucal db upgrade`, or start the server with WIMUCAL_MIGRATE_ON_START=true.")
    else:
        after = " Start the server."
    return f"restored {summary.path} into {settings.data_dir}: {_contents(summary)}.{after}"


def _command(name: str, arguments, do) -> SimpleNamespace:
    def run(args: argparse.Namespace) -> int:
        try:
            print(do(args), file=sys.stderr)
        except (ValidationError, BackupError) as exc:
            print(f"wimucal {name}: {exc}", file=sys.stderr)
            return 2
        return 0
    return SimpleNamespace(add_arguments=arguments, run=run)


backup = _command("backup", _backup_arguments, _backup)
restore = _command("restore", _restore_arguments, _restore)
