"""`wimucal user add`, `wimucal station add`, `wimucal token create` (and revoke): run on the
server, against the database the server uses (WIMUCAL_* settings or --database-url).

A station or API token is printed once, on stdout alone so a script can capture it; only its
hash is stored. Each change is written to the audit log as "cli".
"""
from __future__ import annotations

import argparse
import getpass
import sys
from collections.abc import Callable
from types import SimpleNamespace

from pydantic import ValidationError

from app.cli_settings import add_database_arguments, database_settings
from app.db import DatabaseNotReady, make_engine, make_session_factory, prepare_database
from app.models import ROLES, TOKEN_SCOPES
from app.services import ServiceError, audit, stations, tokens, users

ACTOR = "cli"  # the audit log's name for whoever holds a shell on the server


def _read_password(args: argparse.Namespace) -> str:
    if args.password_stdin:
        return sys.stdin.readline().rstrip("\r\n")
    first = getpass.getpass(f"password for {args.username}: ")
    if first != getpass.getpass("again: "):
        raise ServiceError("the two passwords differ")
    return first


def _user_add(session, args) -> str:
    user = users.create_user(session, args.username, args.role, _read_password(args))
    audit.record(session, ACTOR, "user-add", f"user:{user.username}", {"role": user.role})
    return f"user {user.username!r} added with role {user.role}"


def _station_add(session, args) -> str:
    station, token = stations.create_station(session, args.name)
    audit.record(session, ACTOR, "station-add", f"station:{station.name}")
    print(token)
    return f"station {station.name!r} added; its token (above) is shown only this once"


def _station_revoke(session, args) -> str:
    station = stations.revoke_station(session, args.name)
    audit.record(session, ACTOR, "station-revoke", f"station:{station.name}")
    return f"station {station.name!r} revoked"


def _token_create(session, args) -> str:
    token, plaintext = tokens.create_token(session, args.name, args.scope, ACTOR)
    audit.record(session, ACTOR, "token-create", f"token:{token.name}", {"scope": token.scope})
    print(plaintext)
    return (f"API token {token.name!r} (scope {token.scope}) created; send it as "
            "'Authorization: Bearer <token>'. It is shown only this once")


def _token_revoke(session, args) -> str:
    token = tokens.revoke_token(session, args.name)
    audit.record(session, ACTOR, "token-revoke", f"token:{token.name}")
    return f"API token {token.name!r} revoked"


def _command(actions: dict[str, tuple[str, Callable, Callable]]) -> SimpleNamespace:
    """A subcommand for app/cli.py: actions name -> (help, add_arguments, do)."""
    def add_arguments(parser: argparse.ArgumentParser) -> None:
        sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
        for name, (help_text, arguments, do) in actions.items():
            p = sub.add_parser(name, help=help_text, description=help_text)
            arguments(p)
            add_database_arguments(p)
            p.set_defaults(_do=do)
    return SimpleNamespace(add_arguments=add_arguments, run=_run)


def _run(args: argparse.Namespace) -> int:
    try:
        settings = database_settings(args)
        engine = make_engine(settings.database_url)
        try:
            prepare_database(engine, settings.database_url, migrate=settings.migrate_on_start)
            with make_session_factory(engine)() as session:
                message = args._do(session, args)
                session.commit()
        finally:
            engine.dispose()
    except (ValidationError, DatabaseNotReady, ServiceError) as exc:
        print(f"wimucal {args.command} {args.action}: {getattr(exc, 'message', exc)}",
              file=sys.stderr)
        return 2
    print(message, file=sys.stderr)
    return 0


def _username_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("username")
    p.add_argument("--role", required=True, choices=ROLES)
    p.add_argument("--password-stdin", action="store_true",
                   help="read the password from the first line of stdin instead of a prompt")


def _name_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("name")


def _token_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name")
    p.add_argument("--scope", default="export", choices=TOKEN_SCOPES,
                   help="what the token may read (default: export)")


user = _command({"add": ("add a user who logs in to the web pages and the API",
                         _username_arguments, _user_add)})
station = _command({"add": ("add a station and print its agent's token once",
                            _name_argument, _station_add),
                    "revoke": ("revoke a station's token", _name_argument, _station_revoke)})
token = _command({"create": ("create a read-only API token and print it once",
                             _token_arguments, _token_create),
                  "revoke": ("revoke an API token", _name_argument, _token_revoke)})
