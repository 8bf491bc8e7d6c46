"""`wimucal analyze` on run directories written to disk: outputs, JSON, and bad input."""
import json
import shutil

import numpy as np
import pytest

from app.cli import main
from app.contracts.rundir import RunDirWriter
from tests.app.calibration.montecarlo import make_unit, simulate_run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    truth, _ = make_unit(11)
    run = simulate_run(truth, 11).run
    path = tmp_path_factory.mktemp("runs") / "run"
    header = {k: v for k, v in run.header.items()}
    header["channels"] = [{"name": c.name, "kind": c.kind, "unit": c.unit} for c in run.channels]
    writer = RunDirWriter(path, header)
    for s in run.steps[::2] + run.steps[-1:]:  # every other step keeps the test quick
        writer.write_step(s.index, s.commanded_rate_dps, s.t_s, s.table_rate_dps, s.codes)
    return path


def test_json_for_one_channel_and_the_files_written(run_dir, capsys):
    assert main(["analyze", str(run_dir), "--channel", "gyro_z_440", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["channel"] == "gyro_z_440" and out["method"] == "robust"
    document = json.loads((run_dir / "calibration.json").read_text())
    assert document["channels"][0]["zero_offset_lsb"] == out["zero_offset_lsb"]
    assert document["model"]["direction"] == "raw -> physical"
    assert "gyro_z_440" in (run_dir / "report.md").read_text()
    html = (run_dir / "response.html").read_text()
    assert "src=\"https://cdn" not in html and len(html) > 1_000_000
    assert "Plotly.newPlot" in html and "linear range" in html


def test_json_list_for_every_excited_channel_and_slope_method(run_dir, capsys):
    argv = ["analyze", str(run_dir), "--json", "--method", "slope", "--threshold", "0.02"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert [c["channel"] for c in out] == [f"gyro_{a}_{r}" for r in ("440", "2000") for a in "xyz"]
    assert {c["method"] for c in out} == {"slope"} and out[0]["threshold"] == 0.02
    assert "mag_x" in (run_dir / "report.md").read_text()  # listed as not excited


def spoil_line(path, lineno):
    lines = path.read_text().splitlines()
    lines[lineno - 1] = "x" + lines[lineno - 1]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("break_it, expected", [
    (lambda d: (d / "run.json").unlink(), "run.json: no such file"),
    (lambda d: (d / "step_000.csv").unlink(), "step_000.csv: no such file"),
    (lambda d: spoil_line(d / "step_002.csv", 3), "step_002.csv:3:"),
    (lambda d: None, "run.json:"),
])
def test_bad_input_names_file_and_line(run_dir, tmp_path, capsys, break_it, expected):
    broken = tmp_path / "broken"
    shutil.copytree(run_dir, broken)
    break_it(broken)
    argv = ["analyze", str(broken)] + (["--channel", "gyro_q"] if expected == "run.json:" else [])
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert expected in err


def test_too_few_usable_steps_names_the_steps_line(tmp_path, capsys):
    codes = np.full((50, 1), 2000)
    writer = RunDirWriter(tmp_path, {"stimulus": "rate", "device_serial": "X",
                                     "sample_rate_hz": 100,
                                     "channels": [{"name": "gyro_z_440", "kind": "gyroscope",
                                                   "unit": "deg/s"}]})
    for i, rate in enumerate((0.0, 10.0)):
        writer.write_step(i, rate, np.arange(50) / 100, np.full(50, rate), codes + 37 * i)
    assert main(["analyze", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "too few usable steps" in err and "run.json:" in err
