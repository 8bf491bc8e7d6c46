"""`wimucal serve`: the web server under uvicorn, configured by WIMUCAL_* settings or flags."""
from __future__ import annotations

import argparse
import sys

import uvicorn
from pydantic import ValidationError

from app.db import DatabaseNotReady
from app.main import create_app
from app.settings import Settings

# On SIGTERM, how long open connections may finish before they are closed: live pages hold
# SSE streams for up to a minute (app/routes/live.py), and EventSource reconnects by itself.
GRACEFUL_SHUTDOWN_S = 5
# flag -> Settings field; a flag given on the command line overrides the environment.
OVERRIDES = {"host": "host", "port": "port", "database_url": "database_url",
             "data_dir": "data_dir"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    fields = Settings.model_fields
    parser.add_argument("--host", help=fields["host"].description)
    parser.add_argument("--port", type=int, help=fields["port"].description)
    parser.add_argument("--database-url", help=fields["database_url"].description)
    parser.add_argument("--data-dir", help=fields["data_dir"].description)


def settings_from(args: argparse.Namespace) -> Settings:
    given = {field: getattr(args, flag) for flag, field in OVERRIDES.items()
             if getattr(args, flag) is not None}
    return Settings(**given)


def run(args: argparse.Namespace) -> int:
    try:
        settings = settings_from(args)
        app = create_app(settings)
    except (ValidationError, DatabaseNotReady) as exc:
        print(f"wimucal serve: {exc}", file=sys.stderr)
        return 2
    print(f"wimucal serving on http://{settings.host}:{settings.port} "
          f"(API docs at /docs)", flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="info",
                timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
    return 0
