"""The calibration plan: its runs, what satisfies an item, its table time."""
from __future__ import annotations

import pytest

from app.contracts.plan import PLANS, plan_for
from app.contracts.profiles import get_profile

PLAN = PLANS["tyndall-imu-v3"]


def test_the_plan_is_nine_static_six_rate_and_three_centripetal_runs():
    runs = PLAN.runs()
    assert [p for p, *_ in runs].count("static") == 9  # six positions, +x +y +z again
    assert [p for p, *_ in runs].count("unitrate") == 6
    assert [p for p, *_ in runs].count("acctst") == 3
    # One unitrate run satisfies both gyro ranges at its mounting.
    assert ("unitrate", "+y,+x", None, ("rate:+y:440", "rate:+y:2000")) in runs
    assert {k for *_, keys in runs for k in keys} == {i.key for i in PLAN.items}


def test_the_plan_fits_in_twenty_minutes_of_table_time():
    assert PLAN.table_time_s() <= 20 * 60
    assert get_profile("static").table_time_s() == pytest.approx(12.5)


@pytest.mark.parametrize(("key", "stimulus", "profile", "orientation", "expected"), [
    ("rate:+y:2000", "rate", "unitrate", "+y", True),
    ("rate:+y:2000", "rate", "gyrtst2p", "+y,-z", True),     # inward does not matter at r = 0
    ("rate:+y:2000", "rate", "gyrfine", "+y", False),        # +-500 deg/s: not the 2000 range
    ("rate:+y:440", "rate", "gyrfine", "+y", True),
    ("rate:+y:440", "rate", "unitrate", "-y", False),
    ("static:-x", "static", "static", "-x,+z", True),
    ("centripetal:+z,+x", "centripetal", "acctst", "+z,+x", True),
    ("centripetal:+z,+x", "centripetal", "acctst", "+z,+y", False),
    ("static:-x", "static", "static", "sideways", False),
])
def test_which_runs_satisfy_an_item(key, stimulus, profile, orientation, expected):
    assert PLAN.item(key).satisfies(stimulus, profile, orientation) is expected


def test_a_model_without_a_plan_is_named():
    with pytest.raises(ValueError, match="device model 'x' has no calibration plan; plans "
                                         "exist for: tyndall-imu-v3"):
        plan_for("x")


def test_a_repeat_needs_a_second_distinct_run_at_its_mounting():
    first = (1, "static", "static", "+z")
    coverage = PLAN.coverage([first])
    assert coverage["static:+z"] == (1,)
    assert coverage["static:+z:again"] == ()  # the same run never counts twice
    coverage = PLAN.coverage([first, (2, "rate", "unitrate", "+z"), (3, "static", "static", "+z")])
    assert coverage["static:+z"] == (1, 3)
    assert coverage["static:+z:again"] == (3,)
    assert coverage["rate:+z:440"] == coverage["rate:+z:2000"] == (2,)


def test_each_repeat_comes_after_its_axis_down_runs():
    keys = [keys for *_, keys in PLAN.runs()]
    for axis in "zxy":
        again = keys.index((f"static:+{axis}:again",))
        assert keys.index((f"rate:-{axis}:440", f"rate:-{axis}:2000")) == again - 1
