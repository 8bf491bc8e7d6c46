"""The `wimucal` command: one entry point, one module per subcommand.

Each subcommand module exposes `add_arguments(parser)` and `run(args) -> int` (or names an
object that does, as "module:attribute"). Only the chosen module is imported, so
`wimucal capture` on a lab PC never loads the web server.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("agent.sim.cli", "run the simulated turntable and WIMU base station on ptys"),
    "capture": ("agent.capture_cli", "run one stepped test and write a run directory"),
    "analyze": ("app.analyze", "compute calibrations from a run directory"),
    "import": ("app.import_cli", "upload a run directory (older captures, other tools) to the "
               "server"),
    "agent": ("agent.station_cli", "connect a station to the server and run what it asks"),
    "programs": ("agent.programs_cli", "check or upload the turntable controller's stored "
                 "programs"),
    "serve": ("app.serve_cli", "run the web server"),
    "demo": ("app.demo_cli", "server on embedded SQLite plus a simulated station"),
    "user": ("app.user_cli:user", "add users (operator, qa, admin)"),
    "station": ("app.user_cli:station", "add or revoke stations and their agent tokens"),
    "token": ("app.user_cli:token", "create or revoke read-only API tokens"),
    "backup": ("app.backup_cli:backup", "copy the server's SQLite database and files while it "
               "runs"),
    "restore": ("app.backup_cli:restore", "put a backup back into a (stopped) server's data dir"),
    "db": ("app.db_cli", "the database schema: upgrade it to this version's"),
}


def build_parser(chosen: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wimucal", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (target, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module_name, _, attribute = target.partition(":")
            module = importlib.import_module(module_name)
            command = getattr(module, attribute) if attribute else module
            command.add_arguments(p)
            p.set_defaults(_run=command.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(chosen if chosen in SUBCOMMANDS else None).parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
