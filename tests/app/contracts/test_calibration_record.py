"""The channel calibration record round-trips: to_dict() -> JSON -> from_dict() is the same.

Property-tested over records built from the dataclasses' own type hints, so a field added
later is covered without touching the test; and a stored record of the first layout (no
`format`, as the database holds from before the typed record) still reads.
"""
from __future__ import annotations

import dataclasses
import json
import types
import typing

import pytest
from hypothesis import given
from hypothesis import strategies as st

from app.contracts.calibration import FORMAT, FORMATS, ChannelCalibration

FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)
TEXT = st.text(max_size=12)


def strategy_for(hint: typing.Any) -> st.SearchStrategy[typing.Any]:
    """Values of a type hint: dataclasses field by field, finite floats (the record's rule)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        hints = typing.get_type_hints(hint)
        return st.builds(hint, **{f.name: strategy_for(hints[f.name])
                                  for f in dataclasses.fields(hint)})
    if origin in (typing.Union, types.UnionType):
        return st.one_of(*(strategy_for(a) for a in args))
    if origin is typing.Literal:
        return st.sampled_from(args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return st.lists(strategy_for(args[0]), max_size=4).map(tuple)
        return st.tuples(*(strategy_for(a) for a in args))
    simple: dict[typing.Any, st.SearchStrategy[typing.Any]] = {
        float: FINITE, int: st.integers(-2**53, 2**53), str: TEXT, bool: st.booleans(),
        type(None): st.none()}
    return simple[hint]


@given(strategy_for(ChannelCalibration))
def test_to_dict_and_from_dict_round_trip_through_json(record):
    text = json.dumps(record.to_dict(), allow_nan=False)
    assert ChannelCalibration.from_dict(json.loads(text)) == record


@given(strategy_for(ChannelCalibration))
def test_a_record_of_the_first_layout_reads(record):
    stored = record.to_dict()
    del stored["format"]
    assert ChannelCalibration.from_dict(stored).format == FORMAT


def test_from_dict_says_what_does_not_fit():
    with pytest.raises(ValueError, match="sensitivity"):
        ChannelCalibration.from_dict({"channel": "gyro_z_440", "sensitivity": "steep"})


@given(strategy_for(ChannelCalibration))
def test_a_stored_layout_1_record_reads_without_the_drift_fields(record):
    stored = record.to_dict()
    for name in ("drift", "temperature", "budgets", "flags"):
        del stored[name]
    stored["format"] = FORMATS[0]
    read = ChannelCalibration.from_dict(stored)
    assert read.format == FORMATS[0] and read.budgets == () and read.drift is None


def test_an_unknown_layout_is_refused_by_name():
    with pytest.raises(ValueError, match="wimucal-channel-calibration/9"):
        ChannelCalibration.from_dict({"format": "wimucal-channel-calibration/9"})
