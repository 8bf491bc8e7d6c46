"""Hub events round-trip through JSON-able data (what a bus between replicas carries)."""
from __future__ import annotations

import json

import pytest

from app.services import hub_events
from app.services.hub_events import RunBegan, RunFinal, StationOnline, StationStatus, StepStored

EVENTS = [
    StationOnline("lab-1", True),
    StationStatus("lab-1", {"run_id": 3, "state": "RUN", "packets_rejected": {"crc": 2}}),
    RunBegan(3, "lab-1"),
    StepStored(3, "lab-1", 0, 10.0, 200, 9.98, {"gyro_z_440": 512.5, "acc_x": None}),
    RunFinal(3, "lab-1", "aborted", "e-stop pressed", 2),
]


@pytest.mark.parametrize("event", EVENTS, ids=lambda e: e.type)
def test_an_event_round_trips_through_json(event):
    data = json.loads(json.dumps(hub_events.to_dict(event)))
    assert data["type"] == event.type
    assert hub_events.from_dict(data) == event


def test_an_unknown_kind_is_refused_naming_the_kinds():
    with pytest.raises(ValueError, match="expected a hub event type.*got 'snapshot'"):
        hub_events.from_dict({"type": "snapshot", "station": "lab-1"})
