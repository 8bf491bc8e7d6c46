"""Acceptance limits: the seeded rows after migration, and pass/marginal/fail at the edges."""
from __future__ import annotations

import pytest

from app.db import make_engine, make_session_factory, upgrade_database
from app.models import AcceptanceLimit
from app.services.limits import FAIL, MARGINAL, NO_LIMIT, PASS, judge, load_limits, worst


@pytest.fixture(scope="module")
def limit_set(tmp_path_factory):
    url = f"sqlite:///{tmp_path_factory.mktemp('limits') / 'limits.db'}"
    upgrade_database(url)
    engine = make_engine(url)
    with make_session_factory(engine)() as session:
        yield load_limits(session)
    engine.dispose()


@pytest.mark.parametrize("value, outcome", [
    (None, NO_LIMIT), (0.9, FAIL), (1.0, MARGINAL), (1.19, MARGINAL), (1.2, PASS),
    (2.8, PASS), (2.81, MARGINAL), (3.0, MARGINAL), (3.01, FAIL),
])
def test_judge_two_sided(value, outcome):
    limit = AcceptanceLimit(low=1.0, high=3.0, units="x", marginal_band=0.2)
    assert judge(value, limit) == outcome


@pytest.mark.parametrize("value, outcome", [(-5.0, PASS), (0.79, PASS), (0.9, MARGINAL),
                                            (1.5, FAIL)])
def test_judge_open_low_bound(value, outcome):
    assert judge(value, AcceptanceLimit(low=None, high=1.0, units="%FS",
                                        marginal_band=0.2)) == outcome


def test_no_limit_when_nothing_matches():
    assert judge(2.0, None) == NO_LIMIT


@pytest.mark.parametrize("channel, quantity, value, outcome", [
    ("gyro_x_440", "zero_offset_lsb", 2211.84, PASS),       # datasheet
    ("gyro_y_440", "zero_offset_lsb", 2378.852656, MARGINAL),  # paper Table II, test 2
    ("gyro_z_440", "sensitivity", 3.719168, PASS),
    ("gyro_x_440", "sensitivity", 1.740461, FAIL),          # paper test 1 read the wrong output
    ("gyro_x_2000", "sensitivity", 0.82, PASS),
    ("gyro_x_2000", "nonlinearity_pct_fs", 0.9, MARGINAL),  # the kind-wide "*" row
    ("acc_z", "sensitivity", 256.0, PASS),
    ("mag_x", "sensitivity", 1300.0, NO_LIMIT),             # no magnetometer limits seeded
])
def test_seeded_limits(limit_set, channel, quantity, value, outcome):
    assert limit_set.judge(channel, quantity, value) == outcome


@pytest.mark.parametrize("quantity, value, outcome", [
    ("zero_offset_lsb", 2211.0, PASS),   # an offset is limited on every channel
    ("sensitivity", 0.01, NO_LIMIT),     # a cross-axis sensitivity is near zero by design
])
def test_cross_axis_channels_are_judged_only_where_a_limit_applies_to_any_role(
        limit_set, quantity, value, outcome):
    assert limit_set.judge("gyro_x_440", quantity, value, role="cross-axis") == outcome


def test_longest_glob_wins(limit_set):
    assert limit_set.find("gyro_x_440", "sensitivity").channel_glob == "gyro_*_440"


def test_worst_outcome():
    assert worst([PASS, MARGINAL, NO_LIMIT]) == MARGINAL
    assert worst([PASS, FAIL, MARGINAL]) == FAIL
    assert worst([]) == NO_LIMIT


def test_limits_migration_matches_the_model(tmp_path):
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    from app.models import Base
    url = f"sqlite:///{tmp_path / 'schema.db'}"
    upgrade_database(url)
    engine = make_engine(url)
    with engine.connect() as connection:
        diff = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    engine.dispose()
    assert [d for d in diff if "acceptance_limits" in repr(d)] == []
