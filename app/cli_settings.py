"""The database flags of the server-side maintenance commands (`user`, `station`, `token`,
`backup`, `restore`, `db`): they act on the database the server uses, from the same WIMUCAL_*
settings, which --database-url and --data-dir override."""
from __future__ import annotations

import argparse

from app.settings import Settings

_FLAGS = ("database_url", "data_dir")


def add_database_arguments(parser: argparse.ArgumentParser) -> None:
    fields = Settings.model_fields
    parser.add_argument("--database-url", help=fields["database_url"].description)
    parser.add_argument("--data-dir", help=fields["data_dir"].description)


def database_settings(args: argparse.Namespace) -> Settings:
    """Settings from the environment, with the flags given on the command line over them;
    raises pydantic.ValidationError for a bad value."""
    return Settings(**{flag: value for flag in _FLAGS
                       if (value := getattr(args, flag)) is not None})
