"""`wimucal simulate` and `wimucal capture` as real processes, talking over real ptys."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agent.sim.station import send_control
from agent.sim.wimu import SensorModel, UnitTruth, kinematics
from app.contracts.orientation import Mount
from app.contracts.rundir import read_run_dir

WIMUCAL = [sys.executable, "-m", "app.cli"]
TIME_SCALE = 10.0


@pytest.fixture
def simulator(tmp_path):
    """A `wimucal simulate` process; yields its JSON line as a dict."""
    process = subprocess.Popen(
        [*WIMUCAL, "simulate", "--seed", "7", "--time-scale", str(TIME_SCALE),
         "--truth-out", str(tmp_path / "truth.json"), "--control", str(tmp_path / "ctl.sock")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = process.stdout.readline()
        assert line, process.stderr.read()
        yield json.loads(line)
    finally:
        process.send_signal(signal.SIGTERM)
        assert process.wait(10) == 0, process.stderr.read()


def capture(simulator: dict, out, *extra: str, timeout_s: float = 30.0):
    return subprocess.run(
        [*WIMUCAL, "capture", "--turntable", simulator["turntable"], "--base-station",
         simulator["base_station"], "--serial", "SN-CLI-1", "--out", str(out), *extra],
        capture_output=True, text=True, timeout=timeout_s)


def wait_for_first_step(run_dir, timeout_s: float = 20.0) -> None:
    """Until the capture has a step on disk: its program is running."""
    header_path = run_dir / "run.json"
    deadline_s = time.monotonic() + timeout_s
    while time.monotonic() < deadline_s:
        if header_path.exists() and json.loads(header_path.read_text())["steps"]:
            return
        time.sleep(0.05)
    raise AssertionError(f"no step in {run_dir} after {timeout_s:g} s")


def test_quick_run_agrees_with_the_truth_file(simulator, tmp_path):
    """The issue's acceptance test: a quick simulated run, its step means against the truth."""
    started_s = time.monotonic()
    done = capture(simulator, tmp_path / "run", "--profile", "quick")
    assert time.monotonic() - started_s < 30.0
    assert done.returncode == 0, done.stderr
    assert "completed: 8 steps" in done.stderr

    truth = UnitTruth.from_json(simulator["truth"])
    run = read_run_dir(tmp_path / "run")
    assert run.header["unit_id"] == truth.unit_id
    channel = f"gyro_{run.header['aligned_axis']}_440"
    column = run.channel_index(channel)
    params = truth.channels[channel]
    model = SensorModel(truth, run.header["sample_rate_hz"], seed=0)
    mount = Mount.parse(run.header["orientation"])
    t0_s = run.header["first_sequence"] / run.header["sample_rate_hz"]
    for step in run.steps:
        sim_t_s = t0_s + step.t_s
        rate = np.full(len(sim_t_s), step.commanded_rate_dps)
        omega, force, field = kinematics(mount, 0.0, 0.0, np.zeros_like(rate), rate,
                                         np.zeros_like(rate))
        expected = model.expected_codes(omega, force, field,
                                        truth.temperature_degC(sim_t_s))[:, column].mean()
        codes = step.codes[:, column]
        stderr_lsb = codes.std(ddof=1) / math.sqrt(len(codes))
        # The bias random walk has wandered since power-on: allow for its spread too.
        walk_lsb = params.bias_walk_lsb_per_rts * math.sqrt(sim_t_s[-1])
        tolerance_lsb = 4 * math.hypot(stderr_lsb, walk_lsb)
        assert abs(codes.mean() - expected) < tolerance_lsb, (step.index, codes.mean(), expected)


def test_capture_refuses_bad_input_with_what_was_expected(simulator, tmp_path):
    done = capture(simulator, tmp_path / "run", "--profile", "acctst")
    assert done.returncode == 2
    assert "needs the mounting radius" in done.stderr
    done = capture(simulator, tmp_path / "run", "--profile", "quick", "--orientation", "z")
    assert done.returncode == 2 and "expected a sign and an axis" in done.stderr


def test_ctrl_c_aborts_cleanly_and_keeps_the_steps(simulator, tmp_path):
    process = subprocess.Popen(
        [*WIMUCAL, "capture", "--turntable", simulator["turntable"], "--base-station",
         simulator["base_station"], "--serial", "SN-CLI-2", "--out", str(tmp_path / "run"),
         "--profile", "gyrfine"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for_first_step(tmp_path / "run")
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=20)
    assert process.returncode == 3, stderr
    header = read_run_dir(tmp_path / "run").header
    assert (header["outcome"], header["reason"]) == ("aborted", "interrupted by the operator")
    assert header["steps"]
    table_rate_dps = send_control(simulator["control"], "status")["table_rate_dps"]
    deadline_s = time.monotonic() + 5.0
    while abs(table_rate_dps) > 1e-6 and time.monotonic() < deadline_s:
        time.sleep(0.05)  # the table decelerates after the stop command
        table_rate_dps = send_control(simulator["control"], "status")["table_rate_dps"]
    assert table_rate_dps == pytest.approx(0.0, abs=1e-6)


def test_estop_through_the_control_socket_ends_the_run(simulator, tmp_path):
    process = subprocess.Popen(
        [*WIMUCAL, "capture", "--turntable", simulator["turntable"], "--base-station",
         simulator["base_station"], "--serial", "SN-CLI-3", "--out", str(tmp_path / "run"),
         "--profile", "gyrfine"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Pressed before the program starts, the e-stop would refuse EXEC (an error, not abort).
    wait_for_first_step(tmp_path / "run")
    assert send_control(simulator["control"], "estop on") == {"ok": True}
    _, stderr = process.communicate(timeout=20)
    assert process.returncode == 3
    assert "e-stop pressed" in stderr
