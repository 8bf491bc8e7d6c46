"""The equipment register: certificates appended, due states, what a run needs, the refusal
of a run whose reference is out of date (API and start form), the admin's audited override,
the references each run records, and the dashboard's list of what falls due."""
from __future__ import annotations

from datetime import date, timedelta

import pytest

from app.models import AuditEvent, RunReference
from app.services import Conflict, Invalid, equipment, profiles, runs, stations

# Only dates on or before today are built from it: the suite may run past midnight.
TODAY = equipment.today()


@pytest.fixture
def station(session_factory):
    with session_factory() as session:
        profiles.sync_profiles(session)
        stations.create_station(session, "lab-e")
        session.commit()
    return "lab-e"


def _turntable(session, station: str, calibrated_on: date, interval_days: int = 365,
               number: str = "NSC-2026-001"):
    table = equipment.register(session, station, "turntable", "Newmark NSC-1S #4411", "quinn")
    equipment.record_calibration(session, table.id, certificate_number=number,
                                 calibrated_by="National Lab", calibrated_on=calibrated_on,
                                 interval_days=interval_days, actor="quinn")
    return table


def _run(session, station: str, profile: str = "quick", **extra):
    return runs.create_run(session, station_name=station, device_serial="WIMU-E1",
                           profile_name=profile, orientation="+z",
                           radius_m=0.1 if profile == "acctst" else None, operator="ann",
                           **extra)


@pytest.mark.parametrize("days_ago, state", [(0, "in date"), (340, "due soon"),
                                             (365, "due soon"), (366, "overdue")])
def test_due_states(session, station, days_ago, state):
    table = _turntable(session, station, TODAY - timedelta(days=days_ago))
    assert equipment.status(table, TODAY).state == state


def test_the_newest_certificate_is_in_force_and_registering_retires_the_old(session, station):
    table = _turntable(session, station, TODAY - timedelta(days=400))
    equipment.record_calibration(session, table.id, certificate_number="NSC-2026-002",
                                 calibrated_by="National Lab", calibrated_on=TODAY,
                                 interval_days=180, actor="quinn")
    current = equipment.status(table, TODAY)
    assert current.calibration.certificate_number == "NSC-2026-002"
    assert current.calibration.due_on == TODAY + timedelta(days=180)
    replacement = equipment.register(session, station, "turntable", "NSC-1S #5000", "quinn")
    assert table.retired_at is not None and replacement.retired_at is None
    assert [e.id for e in equipment.in_service(session)] == [replacement.id]


@pytest.mark.parametrize("field, value, message", [
    ("certificate_number", " ", "certificate number"),
    ("interval_days", 0, "1 to 3650"),
])
def test_a_bad_certificate_is_refused(session, station, field, value, message):
    table = equipment.register(session, station, "turntable", "NSC-1S", "quinn")
    fields = {"certificate_number": "C-1", "calibrated_by": "Lab", "calibrated_on": TODAY,
              "interval_days": 365, field: value}
    with pytest.raises(Invalid, match=message):
        equipment.record_calibration(session, table.id, actor="quinn", **fields)


def test_a_certificate_dated_after_today_is_refused(session, station):
    # Today is read here, not at import: a suite that runs past midnight made the module's
    # TODAY + 1 day today, and the refusal never came.
    table = equipment.register(session, station, "turntable", "NSC-1S", "quinn")
    with pytest.raises(Invalid, match="no later than today"):
        equipment.record_calibration(
            session, table.id, certificate_number="C-1", calibrated_by="Lab",
            calibrated_on=equipment.today() + timedelta(days=1), interval_days=365,
            actor="quinn")


def test_an_out_of_date_turntable_refuses_a_run_and_an_override_is_audited(session, station):
    _turntable(session, station, TODAY - timedelta(days=400))
    with pytest.raises(Conflict, match="NSC-2026-001 fell due on"):
        _run(session, station)
    run = _run(session, station, actor="lab-admin", reference_override="customer deadline")
    [ref] = session.query(RunReference).filter_by(run_id=run.id).all()
    assert (ref.in_date, ref.overridden_by, ref.override_reason) == \
        (False, "lab-admin", "customer deadline")
    event = session.query(AuditEvent).filter_by(action="reference-override").one()
    assert event.subject == f"run:{run.id}" and event.actor == "lab-admin"
    assert "fell due" in event.detail["problems"][0]


def test_a_centripetal_profile_needs_the_radius_gauge_too(session, station):
    _turntable(session, station, TODAY)
    assert _run(session, station).id  # a rate profile needs the turntable only
    with pytest.raises(Conflict, match="no radius gauge in the equipment register"):
        _run(session, station, profile="acctst")


def test_a_station_outside_the_register_runs_and_records_no_reference(session, station):
    run = _run(session, station)
    assert session.query(RunReference).filter_by(run_id=run.id).count() == 0
    assert [s.name for s in equipment.stations_outside_register(session)] == [station]


def test_an_in_date_run_records_its_reference(session, station):
    table = _turntable(session, station, TODAY - timedelta(days=10))
    run = _run(session, station)
    [ref] = equipment.run_references(session, run.id)
    assert (ref.equipment_id, ref.in_date, ref.calibration.certificate_number) == \
        (table.id, True, "NSC-2026-001")


def test_api_refuses_the_run_and_only_an_admin_may_override(client_as, session_factory,
                                                             station):
    with session_factory() as session:
        _turntable(session, station, TODAY - timedelta(days=400))
        session.commit()
    body = {"station": station, "device_serial": "WIMU-E2", "profile": "quick",
            "orientation": "+z"}
    operator = client_as("operator")
    refused = operator.post("/api/v1/runs", json=body)
    assert refused.status_code == 409 and "fell due on" in refused.json()["detail"]
    assert operator.get("/api/v1/runs").json() == []  # nothing half-made
    assert operator.post("/api/v1/runs", json={**body, "reference_override": "x"}) \
        .status_code == 403
    admin = client_as("admin", "lab-admin")
    overridden = admin.post("/api/v1/runs", json={**body, "reference_override": "urgent"})
    # Past the references; the station itself is offline in this test.
    assert overridden.status_code == 409 and "offline" in overridden.json()["detail"]
    events = admin.get("/api/v1/audit", params={"action": "reference-override"}).json()
    assert [e["actor"] for e in events] == ["lab-admin"]
    [item] = admin.get("/api/v1/equipment").json()
    assert (item["state"], item["certificate_number"]) == ("overdue", "NSC-2026-001")


def test_the_register_page_adds_equipment_and_certificates_and_the_dashboard_lists_them(
        client_as, station):
    qa = client_as("qa", "quinn")
    added = qa.post("/equipment", data={"station": station, "kind": "turntable",
                                        "identifier": "NSC-1S #7"}, follow_redirects=False)
    assert added.status_code == 303
    [item] = qa.get("/api/v1/equipment").json()
    assert item["state"] == "no certificate"
    assert "NSC-1S #7" in qa.get("/").text  # no certificate: listed as falling due
    recorded = qa.post(f"/equipment/{item['id']}/calibrations", data={
        "certificate_number": "CAL-77", "calibrated_by": "Lab", "interval_days": "30",
        "calibrated_on": (TODAY - timedelta(days=10)).isoformat()}, follow_redirects=False)
    assert recorded.status_code == 303
    dashboard = qa.get("/").text
    assert "CAL-77" in dashboard and "due soon" in dashboard
    refused = qa.post(f"/equipment/{item['id']}/calibrations", data={
        "certificate_number": "CAL-78", "calibrated_by": "Lab", "interval_days": "many",
        "calibrated_on": TODAY.isoformat()})
    assert refused.status_code == 422 and "whole number of days" in refused.text
    assert client_as("operator").post("/equipment", data={
        "station": station, "kind": "turntable", "identifier": "x"}).status_code == 403
