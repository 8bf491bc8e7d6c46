"""The server fixtures of tests/app (both databases, logged-in clients), shared here."""
from tests.app.conftest import (app, client, client_as, completed_run, database_url,  # noqa: F401
                                engine, session_factory, settings, station_name)
