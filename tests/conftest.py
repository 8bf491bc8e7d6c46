"""Fixtures every part of the suite may use: the databases and servers (tests/fixtures/)."""
pytest_plugins = ["tests.fixtures.database", "tests.fixtures.live_server"]
