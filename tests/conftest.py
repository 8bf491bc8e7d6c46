"""Fixtures every part of the suite may use: the databases and servers (tests/fixtures/)."""
pytest_plugins = ["tests.fixtures.database", "tests.fixtures.live_server"]


def pytest_addoption(parser):
    # tests/conformance: point the agent conformance suite at another agent implementation.
    parser.addoption("--agent-command", default=None,
                     help="the agent under test, a command line with {url} (the server's "
                          "ws:// URL) and {data_dir}; its token is in WIMUCAL_STATION_TOKEN. "
                          "Default: our `wimucal agent` on the simulator.")
