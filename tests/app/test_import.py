"""POST /api/v1/imports and `wimucal import`: a run directory becomes an analysed run, on
both databases; a refused archive stores nothing (confinement: tests/security)."""
from __future__ import annotations

import argparse
import json

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app import import_cli
from app.models import AuditEvent, Calibration, Device, Run, Step
from app.services import imports
from tests.fixtures.database import TEST_PASSWORD
from tests.fixtures.run_data import QUICK_RATES_DPS, SENSITIVITY_LSB_PER_DPS
from tests.security.archives import run_dir_members, write_quick_run_dir, zip_members


def _post(client, archive: bytes, **fields):
    return client.post("/api/v1/imports", data=fields,
                       files={"archive": ("run.zip", archive, "application/zip")})


def _stored_counts(session_factory) -> dict[str, int]:
    with session_factory() as session:
        return {model.__name__: session.scalar(select(func.count()).select_from(model))
                for model in (Run, Step, Device, Calibration, AuditEvent)}


@pytest.fixture
def quick_archive(tmp_path) -> bytes:
    return zip_members(run_dir_members(write_quick_run_dir(tmp_path / "run")))


def test_import_stores_and_analyses_the_run(client_as, quick_archive):
    operator = client_as("operator")
    response = _post(operator, quick_archive)
    assert response.status_code == 201, response.text
    run = response.json()
    assert (run["device_serial"], run["station"], run["status"], run["operator"]) == \
        ("WIMU-IMP1", imports.IMPORT_STATION, "completed", "operator")
    assert [s["index"] for s in run["steps"]] == list(range(len(QUICK_RATES_DPS)))
    assert run["steps"][0]["extra"] == {"dwell_s": 1.0}
    aligned = next(c for c in run["calibrations"] if c["channel"] == "gyro_z_440")
    assert aligned["sensitivity"] == pytest.approx(SENSITIVITY_LSB_PER_DPS, rel=1e-3)
    events = operator.get("/api/v1/runs", params={"device_serial": "wimu-imp1"}).json()
    assert [e["id"] for e in events] == [run["id"]]


def test_import_into_a_named_station_inside_a_folder(client_as, station_name, tmp_path):
    run_dir = write_quick_run_dir(tmp_path / "old-capture", serial="WIMU-IMP2")
    archive = zip_members([("old-capture/", b""), *run_dir_members(run_dir, "old-capture/")])
    response = _post(client_as("admin"), archive, station=station_name, kind="verification")
    assert response.status_code == 201, response.text
    assert (response.json()["station"], response.json()["kind"]) == (station_name, "verification")


def test_a_second_import_of_the_same_run_directory_is_refused(client_as, quick_archive,
                                                              session_factory, tmp_path):
    operator = client_as("operator")
    first = _post(operator, quick_archive).json()
    # Same files, new archive (other timestamps, a folder): still the same run directory.
    again = zip_members(run_dir_members(write_quick_run_dir(tmp_path / "copy"), "copy/"))
    response = _post(operator, again)
    assert response.status_code == 409
    assert f"already imported as run:{first['id']}" in response.json()["detail"]
    assert _stored_counts(session_factory)["Run"] == 1


@pytest.mark.parametrize("role, expected_status", [(None, 401), ("qa", 403)])
def test_import_needs_an_operator(client, client_as, quick_archive, role, expected_status):
    response = _post(client_as(role) if role else client, quick_archive)
    assert response.status_code == expected_status


def _rewrite(run_dir, name: str, edit) -> None:
    path = run_dir / name
    path.write_text(edit(path.read_text()))


# (file to edit, edit, what the 422 must say): each a run directory an older tool might write.
REFUSED_RUN_DIRS = [
    ("step_002.csv", lambda t: t.replace("\n", "\n0.0,abc,1\n", 1), "step_002.csv:2:"),
    ("step_004.csv", lambda t: t + "9.9,0.0,1,2\n", "step_004.csv:"),
    ("run.json", lambda t: t[:-3], "run.json:"),
    ("run.json", lambda t: t.replace('"rate"', '"spin"'), "stimulus 'spin'"),
    ("run.json", lambda t: t.replace('"profile": "quick"', '"profile": "acctst"'),
     "stimulus"),
    ("run.json", lambda t: t.replace('"WIMU-IMP1"', '"WIMU <script>"'), "device serial"),
    ("run.json", lambda t: t.replace('"sample_rate_hz": 200.0', '"sample_rate_hz": NaN'),
     "sample_rate_hz nan: expected a number > 0"),
    # A field the run-directory reader does not check still may not carry NaN into storage.
    ("run.json", lambda t: t.replace('"software_version": "test-1"',
                                     '"software_version": Infinity'),
     "header.software_version is inf"),
    ("run.json", lambda t: t.replace('"orientation": "+z"', '"orientation": 7'),
     "send the orientation form field"),
]


@pytest.mark.parametrize("name, edit, expected", REFUSED_RUN_DIRS)
def test_a_refused_run_directory_stores_nothing(client_as, session_factory, tmp_path, name,
                                                edit, expected):
    operator = client_as("operator")
    before = _stored_counts(session_factory)
    run_dir = write_quick_run_dir(tmp_path / "run")
    _rewrite(run_dir, name, edit)
    response = _post(operator, zip_members(run_dir_members(run_dir)))
    assert response.status_code == 422, response.text
    assert expected in response.json()["detail"]
    assert _stored_counts(session_factory) == before


def test_import_command_uploads_a_run_directory(app, client_as, tmp_path):
    client_as("operator", username="ann")  # a user whose password is TEST_PASSWORD
    run_dir = write_quick_run_dir(tmp_path / "run", serial="WIMU-CLI1")
    (run_dir / "report.md").write_text("analyze's output is not part of the upload\n")
    with TestClient(app) as client:
        stored = import_cli.upload(client, import_cli.build_archive(run_dir), "run.zip", "ann",
                                   TEST_PASSWORD, {"kind": "rerun"})
        assert (stored["device_serial"], stored["kind"]) == ("WIMU-CLI1", "rerun")
        # Logged out afterwards: the session cookie no longer opens anything.
        assert client.get("/api/v1/me").status_code == 401
        with pytest.raises(import_cli.ImportFailed, match="409: this run directory was "
                                                          "already imported"):
            import_cli.upload(client, import_cli.build_archive(run_dir), "run.zip", "ann",
                              TEST_PASSWORD, {})
        with pytest.raises(import_cli.ImportFailed, match="login refused: 401"):
            import_cli.upload(client, b"", "run.zip", "ann", "wrong password!!", {})


def test_import_command_reports_a_bad_directory_before_uploading(tmp_path, capsys):
    run_dir = write_quick_run_dir(tmp_path / "run")
    header = json.loads((run_dir / "run.json").read_text())
    (run_dir / header["steps"][1]["file"]).write_text("t_s,table_rate_dps\n")
    code = import_cli.run(import_cli_args(run_dir))
    assert code == 2
    assert "step_001.csv:1: header" in capsys.readouterr().err


def import_cli_args(run_dir):
    parser = argparse.ArgumentParser()
    import_cli.add_arguments(parser)
    return parser.parse_args([str(run_dir), "--server", "http://127.0.0.1:9", "--user", "ann"])
