"""`wimucal db upgrade`: bring the server's database to the code's schema, on demand.

For a server run with WIMUCAL_MIGRATE_ON_START=false (the upgrade is then a step a person
takes, after a backup), and the command `wimucal serve` names when it refuses an older
database. Acts on the database the server uses (WIMUCAL_* settings, or --database-url /
--data-dir). A database written by a newer wimucal is refused, never downgraded. Exit status
0, or 2 with the reason on stderr.
"""
from __future__ import annotations

import argparse
import sys

from pydantic import ValidationError
from sqlalchemy.exc import SQLAlchemyError

from app.cli_settings import add_database_arguments, database_settings
from app.db import DatabaseNotReady, make_engine, prepare_database, schema_revisions


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    upgrade = sub.add_parser("upgrade", help="run the migrations up to the code's schema",
                             description="run the migrations up to the code's schema")
    add_database_arguments(upgrade)


def run(args: argparse.Namespace) -> int:
    try:
        settings = database_settings(args)
        engine = make_engine(settings.database_url)
        try:
            before, head, _ = schema_revisions(engine)
            prepare_database(engine, settings.database_url, migrate=True)
            safe_url = engine.url.render_as_string(hide_password=True)
        finally:
            engine.dispose()
    except (ValidationError, DatabaseNotReady) as exc:
        print(f"wimucal db upgrade: {exc}", file=sys.stderr)
        return 2
    except SQLAlchemyError as exc:
        print(f"wimucal db upgrade: cannot use the database: {exc.__class__.__name__}: {exc}",
              file=sys.stderr)
        return 2
    if before == head:
        print(f"{safe_url} is already at schema {head}", file=sys.stderr)
    else:
        print(f"{safe_url} upgraded from schema {before or '(empty)'} to {head}",
              file=sys.stderr)
    return 0
