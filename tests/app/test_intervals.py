"""Recalibration intervals per device model: when each unit falls due, on the device page,
in the export, and in the units-due list and API; setting an interval is audited."""
from __future__ import annotations

from datetime import timedelta

from app.models import Run
from app.services import calibrations, equipment, intervals

SERIAL = "WIMU-D1"  # the synthetic unit reports model WIMU-T1 (tests/fixtures/run_data.py)


def _approve_all(session_factory, run_id: int) -> None:
    with session_factory() as session:
        for c in calibrations.list_for_run(session, run_id):
            calibrations.review(session, c.id, "approved", "quinn", None)
        session.commit()


def _age_run(session_factory, run_id: int, days: int) -> None:
    with session_factory() as session:
        run = session.get(Run, run_id)
        run.created_at = run.started_at = run.created_at - timedelta(days=days)
        session.commit()


def test_a_unit_falls_due_its_models_interval_after_its_run(client_as, session_factory,
                                                            completed_run):
    run_id = completed_run(SERIAL)
    _approve_all(session_factory, run_id)
    _age_run(session_factory, run_id, 350)
    today = equipment.today()
    with session_factory() as session:
        due = intervals.due_for_device(session, SERIAL, today)
        assert (due.interval_days, due.state) == (365, "due soon")  # the "*" seed
        assert due.due_on == due.calibrated_on + timedelta(days=365)
    qa = client_as("qa", "quinn")
    assert 'data-state="due soon"' in qa.get(f"/devices/{SERIAL}").text
    [listed] = qa.get("/api/v1/units-due", params={"within_days": 30}).json()
    assert (listed["device_serial"], listed["state"]) == (SERIAL, "due soon")
    assert SERIAL in qa.get("/").text  # the dashboard's "falls due within 30 days"

    assert qa.post("/intervals", data={"device_model": "WIMU-T1", "interval_days": "180"},
                   follow_redirects=False).status_code == 303
    with session_factory() as session:
        assert intervals.due_for_device(session, SERIAL, today).state == "overdue"
    events = client_as("admin").get("/api/v1/audit", params={"action": "interval-set"}).json()
    assert events[0]["detail"] == {"device_model": "WIMU-T1", "before_days": None,
                                   "interval_days": 180}
    page = qa.get("/units-due").text
    assert 'data-serial="WIMU-D1"' in page and "overdue" in page
    refused = qa.post("/intervals", data={"device_model": "WIMU-T1", "interval_days": "0"})
    assert refused.status_code == 422 and "1 to 3650" in refused.text
    assert client_as("operator").post("/intervals", data={
        "device_model": "x", "interval_days": "5"}).status_code == 403


def test_the_export_carries_the_due_date_certificate_and_limits_version(
        client_as, session_factory, completed_run):
    run_id = completed_run(SERIAL)
    _approve_all(session_factory, run_id)
    records = client_as("qa").get("/api/v1/export/calibrations").json()["records"]
    record = records[0]
    assert record["limits_version"] == 1
    assert record["certificate_number"] == f"WC-{record['calibration_id']:06d}"
    assert record["recalibration_interval_days"] == 365
    with session_factory() as session:
        measured = intervals.measured_on(session.get(Run, run_id))
    assert record["recalibration_due_on"] == (measured + timedelta(days=365)).isoformat()
    csv_text = client_as("operator", "o2").get("/api/v1/export/calibrations",
                                               params={"format": "csv"}).text
    assert csv_text.splitlines()[0].endswith(
        "limits_version,certificate_number,recalibration_interval_days,recalibration_due_on")


def test_a_unit_never_approved_is_not_listed(client_as, completed_run):
    completed_run("WIMU-D2")
    assert client_as("qa").get("/api/v1/units-due").json() == []


def test_the_list_agrees_with_each_units_own_due_date(session_factory, completed_run):
    """units_due picks the values in force in SQL; due_for_device asks calibrations.py."""
    old = completed_run("WIMU-D3")
    _approve_all(session_factory, old)
    _age_run(session_factory, old, 200)
    newer = completed_run("WIMU-D3", kind="rerun", seed=1)  # approved: it supersedes
    _approve_all(session_factory, newer)
    aged = completed_run("WIMU-D4", seed=2)
    _approve_all(session_factory, aged)
    _age_run(session_factory, aged, 400)
    pending = completed_run("WIMU-D4", kind="rerun", seed=3)  # not approved: no effect
    assert pending
    today = equipment.today()
    with session_factory() as session:
        listed = {d.device.serial: d for d in intervals.units_due(session, today, None)}
        for serial in ("WIMU-D3", "WIMU-D4"):
            own = intervals.due_for_device(session, serial, today)
            assert (listed[serial].calibrated_on, listed[serial].due_on, listed[serial].state) \
                == (own.calibrated_on, own.due_on, own.state)
        assert listed["WIMU-D3"].state == "in date" and listed["WIMU-D4"].state == "overdue"
        assert [d.device.serial for d in intervals.units_due(session, today, 30)] == ["WIMU-D4"]
