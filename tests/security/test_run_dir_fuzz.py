"""Hypothesis-mutated run directories through agent/rundir.read_run_dir and `wimucal
analyze`: the reader raises only RunDirError naming the file, and analyze exits non-zero
with a message, never a traceback."""
from __future__ import annotations

import json
import shutil

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from app.cli import main as wimucal
from app.contracts.rundir import RunDirError, read_run_dir
from tests.security.archives import write_quick_run_dir

FUZZ = settings(max_examples=80, derandomize=True, database=None, deadline=None,
                suppress_health_check=list(HealthCheck))
json_values = st.recursive(st.none() | st.booleans() | st.integers(-10**6, 10**6) |
                           st.floats() | st.text(max_size=12),
                           lambda inner: st.lists(inner, max_size=3) |
                           st.dictionaries(st.text(max_size=8), inner, max_size=3),
                           max_leaves=8)
HEADER_KEYS = ["format", "device_serial", "stimulus", "radius_m", "centripetal_sign",
               "sample_rate_hz", "channels", "steps"]


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    return write_quick_run_dir(tmp_path_factory.mktemp("pristine") / "run")


def _copy(pristine, tmp_path_factory):
    target = tmp_path_factory.mktemp("mutant") / "run"
    shutil.copytree(pristine, target)
    return target


def _read_expecting_only_run_dir_error(run_dir) -> None:
    try:
        read_run_dir(run_dir)
    except RunDirError as exc:
        assert str(run_dir) in str(exc), f"message names no file: {exc}"


@FUZZ
@given(key=st.sampled_from(HEADER_KEYS), value=json_values)
@example(key="channels", value=5)
def test_mutated_header_field(pristine, tmp_path_factory, key, value):
    run_dir = _copy(pristine, tmp_path_factory)
    header = json.loads((run_dir / "run.json").read_text())
    header[key] = value
    (run_dir / "run.json").write_text(json.dumps(header))
    _read_expecting_only_run_dir_error(run_dir)


@FUZZ
@given(field=st.sampled_from(["index", "commanded_rate_dps", "file"]), value=json_values)
@example(field="file", value=3)
def test_mutated_step_entry(pristine, tmp_path_factory, field, value):
    run_dir = _copy(pristine, tmp_path_factory)
    header = json.loads((run_dir / "run.json").read_text())
    header["steps"][1][field] = value
    (run_dir / "run.json").write_text(json.dumps(header))
    _read_expecting_only_run_dir_error(run_dir)


@FUZZ
@given(data=st.data())
def test_mutated_step_csv(pristine, tmp_path_factory, data):
    run_dir = _copy(pristine, tmp_path_factory)
    path = run_dir / "step_003.csv"
    lines = path.read_text().splitlines()
    line = data.draw(st.integers(0, len(lines) - 1), label="line")
    lines[line] = data.draw(st.text(st.characters(codec="utf-8"), max_size=40) |
                            st.sampled_from(["nan,1,2", "1e309,0,0", "1,2", ",,,,", "1.5"]),
                            label="replacement")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    try:
        read_run_dir(run_dir)
    except RunDirError as exc:
        assert "step_003.csv" in str(exc)


@FUZZ
@given(garbage=st.binary(max_size=64))
@example(garbage=b"\x80")
def test_run_json_replaced_by_bytes(pristine, tmp_path_factory, garbage):
    run_dir = _copy(pristine, tmp_path_factory)
    (run_dir / "run.json").write_bytes(garbage)
    try:
        read_run_dir(run_dir)
    except RunDirError as exc:
        assert "run.json" in str(exc)


@pytest.mark.parametrize("edit, expected", [
    (lambda d: (d / "step_002.csv").write_text("t_s,table_rate_dps\n"), "step_002.csv:1:"),
    (lambda d: (d / "run.json").write_text("{"), "run.json:1:"),
    (lambda d: (d / "step_004.csv").unlink(), "step_004.csv: no such file"),
])
def test_analyze_reports_a_bad_run_directory(pristine, tmp_path_factory, capsys, edit,
                                             expected):
    run_dir = _copy(pristine, tmp_path_factory)
    edit(run_dir)
    code = wimucal(["analyze", str(run_dir), "--json"])
    captured = capsys.readouterr()
    assert code != 0 and expected in captured.err and "Traceback" not in captured.err
