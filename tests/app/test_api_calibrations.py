"""Devices, calibrations and review through the REST API, as a logged-in QA reviewer."""
from __future__ import annotations

from datetime import datetime, timedelta

import pytest

from tests.fixtures.run_data import SENSITIVITY_LSB_PER_DPS


def _aligned(client, run_id, version=1) -> dict:
    return next(c for c in client.get(f"/api/v1/runs/{run_id}/calibrations").json()
                if c["channel"] == "gyro_z_440" and c["version"] == version)


def test_device_history_and_search_ignore_case(client_as, completed_run):
    client = client_as("operator")
    first, second = completed_run("wimu-7"), completed_run("WIMU-7", kind="rerun", seed=1)
    history = client.get("/api/v1/devices/Wimu-7").json()
    assert history["serial"] == "WIMU-7" and history["run_count"] == 2
    assert [r["id"] for r in history["runs"]] == [second, first]
    assert [r["kind"] for r in history["runs"]] == ["rerun", "calibration"]
    assert {c["run_id"] for c in history["calibrations"]} == {first, second}
    assert [d["serial"] for d in client.get("/api/v1/devices?q=mu-7").json()] == ["WIMU-7"]
    assert client.get("/api/v1/devices/nobody").status_code == 404


def test_per_channel_values_need_an_approval(client_as, completed_run):
    client = client_as("qa", "qa-kim")
    run_id = completed_run("wimu-8")
    response = client.get("/api/v1/devices/wimu-8/channel-values")
    assert response.status_code == 404 and "no approved calibration" in response.json()["detail"]
    target = _aligned(client, run_id)
    review = client.post(f"/api/v1/calibrations/{target['id']}/reviews",
                         json={"state": "approved", "comment": "ok"})
    assert review.status_code == 201 and review.json()["reviewer"] == "qa-kim"
    current = client.get("/api/v1/devices/WIMU-8/channel-values").json()
    assert current["model_direction"].startswith("raw_to_physical")
    [channel] = current["channels"]
    assert channel["channel"] == "gyro_z_440"
    assert datetime.fromisoformat(channel["approved_at"]).utcoffset() == timedelta(0)
    assert channel["sensitivity"] == pytest.approx(SENSITIVITY_LSB_PER_DPS, rel=1e-2)


def test_reanalyse_adds_a_version_and_reviews_are_history(client_as, completed_run):
    client = client_as("qa", "qa-kim")
    run_id = completed_run()
    response = client.post(f"/api/v1/runs/{run_id}/calibrations", json={"method": "robust"})
    assert response.status_code == 201
    assert {c["version"] for c in response.json()} == {2}
    assert {c["created_by"] for c in response.json()} == {"qa-kim"}
    slope = client.post(f"/api/v1/runs/{run_id}/calibrations", json={"method": "slope"})
    assert slope.status_code == 201
    assert {(c["version"], c["method"]) for c in slope.json()} == {(3, "slope")}
    target = _aligned(client, run_id, version=2)
    for state in ("approved", "rejected"):
        url = f"/api/v1/calibrations/{target['id']}/reviews"
        assert client.post(url, json={"state": state}).status_code == 201
    detail = client.get(f"/api/v1/calibrations/{target['id']}").json()
    assert detail["qa_state"] == "rejected"
    assert [r["state"] for r in detail["reviews"]] == ["approved", "rejected"]
    assert detail["result"]["model"]["direction"] == "raw -> physical"
    again = client.post(f"/api/v1/calibrations/{target['id']}/reviews",
                        json={"state": "rejected"})
    assert again.status_code == 409


# The reviewer is the logged-in user: a body naming someone else is refused, not believed.
@pytest.mark.parametrize("body", [{"state": "maybe"}, {},
                                  {"state": "approved", "reviewer": "someone-else"}])
def test_bad_review_is_422(client_as, completed_run, body):
    client = client_as("qa")
    target = _aligned(client, completed_run())
    assert client.post(f"/api/v1/calibrations/{target['id']}/reviews",
                       json=body).status_code == 422


def test_catalog_lists_profiles_and_stations(client_as, station_name):
    client = client_as("operator")
    names = [p["name"] for p in client.get("/api/v1/profiles").json()]
    assert names == sorted(["acctst", "azimuth", "gyrdesgn", "gyrdrift", "gyrfine", "gyrtst2p",
                            "quick", "static", "unitrate"])
    assert client.get("/api/v1/stations").json()[0] | {"created_at": None} == {
        "name": "bench-1", "revoked": False, "created_at": None, "last_seen_at": None,
        "online": False}
