"""Fixtures every part of the suite may use: the databases and servers (tests/fixtures/)."""
from pathlib import Path

import pytest

pytest_plugins = ["tests.fixtures.database", "tests.fixtures.live_server"]
ROOT = Path(__file__).resolve().parents[1]


def pytest_addoption(parser):
    # tests/conformance: point the agent conformance suite at another agent implementation.
    parser.addoption("--agent-command", default=None,
                     help="the agent under test, a command line with {url} (the server's "
                          "ws:// URL) and {data_dir}; its token is in WIMUCAL_STATION_TOKEN. "
                          "Default: our `wimucal agent` on the simulator.")


# The longest modules on the clock (pytest --durations, summed per module), longest first, start
# first: under `--dist loadscope` a worker takes whole modules in collection order (with
# `--no-loadscope-reorder`; xdist's own reorder, by number of tests, left the one-test plan
# module for last, where it ran alone for a minute and a half).
LONGEST_FIRST = (
    "tests/e2e/test_faults.py",
    "tests/e2e/test_every_profile.py",
    "tests/pages/test_unit_plan.py",
    "tests/app/calibration/unit/test_unit_montecarlo.py",
    "tests/test_agent_install.py",
    "tests/pages/test_quality.py",
    "tests/e2e/test_end_to_end.py",
    "tests/pages/test_live_resilience.py",
    "tests/security/test_openapi_fuzz.py",
    "tests/e2e/test_verification.py",
    "tests/security/test_ws_messages.py",
    "tests/app/test_unit_calibrations.py",
    "tests/app/calibration/test_table2_end_to_end.py",
    "tests/pages/test_start_form.py",
    "tests/e2e/test_backup.py",
    "tests/e2e/test_replicas.py",
    "tests/pages/test_flow.py",
)


def pytest_collection_modifyitems(items):
    stale = [path for path in LONGEST_FIRST if not (ROOT / path).exists()]
    if stale:
        raise pytest.UsageError(f"tests/conftest.py LONGEST_FIRST names no such module: {stale}")

    def rank(item) -> int:
        path = item.nodeid.split("::", 1)[0]
        return LONGEST_FIRST.index(path) if path in LONGEST_FIRST else len(LONGEST_FIRST)
    items.sort(key=rank)  # stable: the rest keep their order
