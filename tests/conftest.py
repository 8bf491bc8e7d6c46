"""Fixtures every part of the suite may use: the databases and servers (tests/fixtures/)."""
pytest_plugins = ["tests.fixtures.database", "tests.fixtures.live_server"]


def pytest_addoption(parser):
    # tests/conformance: point the agent conformance suite at another agent implementation.
    parser.addoption("--agent-command", default=None,
                     help="the agent under test, a command line with {url} (the server's "
                          "ws:// URL) and {data_dir}; its token is in WIMUCAL_STATION_TOKEN. "
                          "Default: our `wimucal agent` on the simulator.")


# The longest modules (pytest --durations) start first: under `-n 2 --dist loadscope` a worker
# takes whole modules in collection order, and one of these left for last runs alone.
LONGEST_FIRST = (
    "tests/pages/test_unit_plan.py",
    "tests/app/calibration/unit/test_unit_montecarlo.py",
    "tests/e2e/test_faults.py",
    "tests/e2e/test_every_profile.py",
    "tests/pages/test_quality.py",
    "tests/pages/test_live_resilience.py",
    "tests/pages/test_flow.py",
)


def pytest_collection_modifyitems(items):
    def rank(item) -> int:
        path = item.nodeid.split("::", 1)[0]
        return LONGEST_FIRST.index(path) if path in LONGEST_FIRST else len(LONGEST_FIRST)
    items.sort(key=rank)  # stable: the rest keep their order
