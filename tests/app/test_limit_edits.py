"""Limits edited in the browser: each save a whole new version, refused rows say what each
field expects, every save audited; calibrations keep the version they were judged by and a
re-analysis is judged by the new one; a device-model limit beats the general one."""
from __future__ import annotations

import re

import pytest

from app.models import AcceptanceLimit, AuditEvent
from app.pages.limits_form import row_texts
from app.services import Invalid, calibrations, limit_edits
from app.services.limits import current_version, load_limits, load_version


def _rows(session, version: int = 1) -> list[dict[str, str]]:
    return [row_texts(limit) for limit in load_version(session, version).limits]


def _form(rows: list[dict[str, str]], comment: str) -> dict[str, str]:
    form = {"rows": str(len(rows)), "comment": comment}
    for i, row in enumerate(rows):
        form.update({f"row-{i}-{name}": value for name, value in row.items()})
    return form


def _sensitivity_row(rows, glob="gyro_*_440"):
    return next(r for r in rows if r["channel_glob"] == glob and r["quantity"] == "sensitivity")


def test_the_seed_is_version_1_and_saving_adds_version_2(session):
    rows = _rows(session)
    assert current_version(session) == 1 and len(rows) == 8
    _sensitivity_row(rows)["high"] = "3.75"
    version = limit_edits.save_version(session, rows, "tighter gain", "quinn")
    assert version.version == 2 and current_version(session) == 2
    assert load_limits(session).find("gyro_z_440", "sensitivity").high == 3.75
    assert load_version(session, 1).find("gyro_z_440", "sensitivity").high == 4.091
    event = session.query(AuditEvent).filter_by(action="limits-edit").one()
    assert event.subject == "limits:v2" and event.actor == "quinn"
    [change] = event.detail["changes"]
    assert (change["before"]["high"], change["after"]["high"]) == (4.091, 3.75)


def test_a_save_that_changes_nothing_is_refused(session):
    with pytest.raises(Invalid, match="nothing changed"):
        limit_edits.save_version(session, _rows(session), "no-op", "quinn")


@pytest.mark.parametrize("field, value, expected", [
    ("sensor_kind", "barometer", "expected one of"),
    ("channel_glob", "gyro_q_*", "matching at least one gyroscope channel"),
    ("low", "abc", "expected a number"),
    ("high", "3.0", "more than the low bound"),
    ("marginal_band", "-1", "0 or more"),
    ("marginal_band", "0.5", "less than half the span"),
    ("verify_tolerance", "", "positive tolerance"),
    ("quantity", "gain", "expected one of"),
])
def test_a_wrong_field_is_refused_with_what_it_expects(session, field, value, expected):
    rows = _rows(session)
    row = _sensitivity_row(rows)
    row[field] = value
    if field == "verify_tolerance":
        row["verify_by"] = "tolerance"
    with pytest.raises(limit_edits.LimitsInvalid) as refused:
        limit_edits.save_version(session, rows, "bad", "quinn")
    index = rows.index(row)
    assert expected in refused.value.errors[(index, field)]
    assert current_version(session) == 1


def test_duplicate_rows_are_refused(session):
    rows = _rows(session)
    rows.append(dict(_sensitivity_row(rows)))
    with pytest.raises(limit_edits.LimitsInvalid) as refused:
        limit_edits.save_version(session, rows, "dup", "quinn")
    assert "already limits" in refused.value.errors[(len(rows) - 1, "channel_glob")]


def test_a_device_model_limit_beats_the_general_one(session):
    rows = _rows(session)
    special = dict(_sensitivity_row(rows), device_model="WIMU-T2", low="3.6", high="3.8",
                   marginal_band="0.05")
    limit_edits.save_version(session, [*rows, special], "T2 is tighter", "quinn")
    limits = load_limits(session)
    assert limits.find("gyro_z_440", "sensitivity", device_model="WIMU-T2").high == 3.8
    assert limits.find("gyro_z_440", "sensitivity", device_model="WIMU-T1").high == 4.091
    assert limits.find("gyro_z_440", "sensitivity").high == 4.091


def test_a_calibration_keeps_its_version_and_a_reanalysis_is_judged_by_the_new_one(
        client_as, session_factory, completed_run):
    run_id = completed_run("WIMU-L1")
    qa = client_as("qa", "quinn")

    def sensitivity_badge(html: str) -> str:
        cell = re.search(r'data-label="Sensitivity".*?</tr>', html, re.S).group(0)
        return re.search(r'data-outcome="(\w+)"', cell).group(1)

    first = qa.get(f"/runs/{run_id}").text
    assert sensitivity_badge(first) == "pass"
    with session_factory() as session:
        rows = _rows(session)
    # The synthetic unit's 3.7192 lsb/(deg/s) now fails: the gain limit ends at 3.70.
    _sensitivity_row(rows)["high"] = "3.70"
    _sensitivity_row(rows)["marginal_band"] = "0.05"
    saved = qa.post("/limits", data=_form(rows, "gain limit for the new gyro lot"),
                    follow_redirects=False)
    assert saved.status_code == 303 and saved.headers["location"].endswith("?saved=2")
    page = qa.get("/limits").text
    assert 'data-testid="limits-version">version 2' in page and 'value="3.7"' in page
    # The stored calibration was judged by version 1 and still is.
    assert sensitivity_badge(qa.get(f"/runs/{run_id}").text) == "pass"
    reanalysed = qa.post(f"/runs/{run_id}/reanalyse", data={"method": "robust"},
                         follow_redirects=False)
    assert reanalysed.status_code == 303
    with session_factory() as session:
        newest = next(c.id for c in calibrations.list_for_run(session, run_id)
                      if c.channel == "gyro_z_440" and c.version == 2)
    assert sensitivity_badge(qa.get(f"/runs/{run_id}?calibration={newest}").text) == "fail"
    with session_factory() as session:
        versions = {(c.version, c.limits_version)
                    for c in calibrations.list_for_run(session, run_id)}
        assert versions == {(1, 1), (2, 2)}
        assert session.query(AcceptanceLimit).filter_by(version=2).count() == 8


def test_the_page_refuses_a_bad_row_beside_its_field_and_operators_cannot_save(
        client_as, session_factory):
    with session_factory() as session:
        rows = _rows(session)
    rows[0]["low"] = "lots"
    qa = client_as("qa")
    refused = qa.post("/limits", data=_form(rows, "typo"))
    assert refused.status_code == 422
    assert 'data-testid="error-0-low"' in refused.text and 'value="lots"' in refused.text
    operator = client_as("operator")
    assert operator.post("/limits", data=_form(rows, "x")).status_code == 403
    assert "needs the QA role" in operator.get("/limits").text
