"""The production export: every QA decision exactly once, in order, behind the cursor; pulled
with a read-only API token as the puller does, or by a logged-in user."""
from __future__ import annotations

import csv
import io
from datetime import datetime, timedelta

import pytest

from app.services import export, tokens


@pytest.fixture
def puller(client, session_factory):
    """The logged-out client, sending an export token as the puller does."""
    with session_factory() as session:
        _, plaintext = tokens.create_token(session, "prod", "export", "test")
        session.commit()
    client.headers["Authorization"] = f"Bearer {plaintext}"
    return client


def _approve(client, run_id, channel="gyro_z_440", state="approved"):
    target = next(c for c in client.get(f"/api/v1/runs/{run_id}/calibrations").json()
                  if c["channel"] == channel)
    client.post(f"/api/v1/calibrations/{target['id']}/reviews",
                json={"state": state}).raise_for_status()
    return target["id"]


def _pull_all(client, since, limit):
    records = []
    while True:
        page = client.get("/api/v1/export/calibrations",
                          params={"limit": limit, **({"since": since} if since else {})}).json()
        records += page["records"]
        if not page["records"]:
            return records, page["next_cursor"]
        since = page["next_cursor"]


def test_paging_never_misses_or_repeats_and_late_approvals_appear(client_as, puller,
                                                                   completed_run):
    qa = client_as("qa")
    first = completed_run("wimu-1")
    ids = [_approve(qa, first, c) for c in ("gyro_z_440", "gyro_z_2000", "gyro_x_440")]
    records, cursor = _pull_all(puller, None, limit=2)
    assert [r["calibration_id"] for r in records] == ids
    assert records[0]["device_serial"] == "WIMU-1" and records[0]["event"] == "approved"
    assert set(records[0]) == set(export.FIELDS) and records[0]["reviewer"] == "qa"
    for field in ("reviewed_at", "calibrated_at", "run_created_at"):  # with offset, both DBs
        assert datetime.fromisoformat(records[0][field]).utcoffset() == timedelta(0), field
    assert _pull_all(puller, cursor, limit=2) == ([], cursor)  # nothing new, cursor kept
    second = completed_run("wimu-2", seed=4)
    late = _approve(qa, second)
    revoked = _approve(qa, first, "gyro_x_440", state="rejected")
    records, _ = _pull_all(puller, cursor, limit=100)
    assert [(r["calibration_id"], r["event"]) for r in records] == \
        [(late, "approved"), (revoked, "rejected")]


def test_csv_has_the_same_records_and_the_cursor_in_a_header(client_as, puller, completed_run):
    qa = client_as("qa")
    run_id = completed_run()
    _approve(qa, run_id)
    response = puller.get("/api/v1/export/calibrations", headers={"Accept": "text/csv"})
    assert response.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(response.text)))
    json_page = qa.get("/api/v1/export/calibrations").json()  # a logged-in user reads it too
    assert len(rows) == 1 and tuple(rows[0]) == export.FIELDS
    assert float(rows[0]["sensitivity"]) == json_page["records"][0]["sensitivity"]
    assert response.headers["x-next-cursor"] == json_page["next_cursor"]


@pytest.mark.parametrize("params", [{"since": "not-a-cursor"}, {"since": "cmV2aWV3Oi0x"},
                                    {"limit": 0}, {"limit": 5000}])
def test_bad_cursor_or_limit_is_422(puller, params):
    response = puller.get("/api/v1/export/calibrations", params=params)
    assert response.status_code == 422
