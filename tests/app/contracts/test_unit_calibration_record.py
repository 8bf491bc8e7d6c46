"""The unit calibration record round-trips: to_dict() -> JSON -> from_dict() is the same."""
from __future__ import annotations

import json

import pytest
from hypothesis import given, settings

from app.contracts.unit_calibration import FORMAT, UnitCalibration
from tests.app.contracts.test_calibration_record import strategy_for


@settings(max_examples=50)
@given(strategy_for(UnitCalibration))
def test_to_dict_and_from_dict_round_trip_through_json(record):
    text = json.dumps(record.to_dict(), allow_nan=False)
    assert UnitCalibration.from_dict(json.loads(text)) == record


def test_the_fitted_record_round_trips(unit_record):
    assert unit_record.format == FORMAT
    assert UnitCalibration.from_dict(json.loads(json.dumps(unit_record.to_dict()))) == \
        unit_record


def test_from_dict_says_what_does_not_fit():
    with pytest.raises(ValueError, match="accelerometer"):
        UnitCalibration.from_dict({"device_serial": "X", "accelerometer": "level"})
