"""A lab PC installs only the agent's extra, and the station commands work from it.

A fresh virtualenv gets `wimucal[agent]` (numpy, pydantic, pyserial, websockets) from a copy
of the source, no server package: then `wimucal simulate`, `wimucal capture` of a quick run
over the simulator's ptys, and `wimucal agent --help` run from it, and the server's libraries
are absent.
"""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSTALL_TIMEOUT_S = 600.0
RUN_TIMEOUT_S = 120.0
SERVER_LIBRARIES = ("fastapi", "sqlalchemy", "uvicorn", "jinja2", "allantools", "plotly")


@pytest.fixture(scope="module")
def agent_venv(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp("agent-install")
    source = work / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    for package in ("app", "agent"):
        shutil.copytree(ROOT / package, source / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    env_dir = work / "venv"
    venv.create(env_dir, with_pip=True)
    subprocess.run([str(env_dir / "bin" / "pip"), "install", "-q", f"{source}[agent]"],
                   check=True, timeout=INSTALL_TIMEOUT_S)
    return env_dir


def test_the_agent_extra_installs_no_server_library(agent_venv):
    for library in SERVER_LIBRARIES:
        found = subprocess.run([str(agent_venv / "bin" / "python"), "-c", f"import {library}"],
                               capture_output=True, timeout=RUN_TIMEOUT_S)
        assert found.returncode != 0, f"{library} is installed with the agent's extra"


def test_agent_help_runs_from_the_agent_extra(agent_venv):
    done = subprocess.run([str(agent_venv / "bin" / "wimucal"), "agent", "--help"],
                          capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    assert "--server" in done.stdout and "--turntable" in done.stdout


def test_simulate_and_capture_run_from_the_agent_extra(agent_venv, tmp_path):
    wimucal = str(agent_venv / "bin" / "wimucal")
    simulator = subprocess.Popen([wimucal, "simulate", "--seed", "3", "--time-scale", "10"],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 cwd=tmp_path)
    try:
        assert simulator.stdout is not None  # stdout=PIPE
        line = simulator.stdout.readline()
        assert line, simulator.communicate(timeout=RUN_TIMEOUT_S)[1]
        ports = json.loads(line)
        done = subprocess.run(
            [wimucal, "capture", "--turntable", ports["turntable"], "--base-station",
             ports["base_station"], "--profile", "quick", "--serial", "SN-AGENT-ONLY",
             "--out", str(tmp_path / "run")],
            capture_output=True, text=True, timeout=RUN_TIMEOUT_S, cwd=tmp_path)
    finally:
        simulator.send_signal(signal.SIGTERM)
        simulator.wait(RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout + done.stderr
    header = json.loads((tmp_path / "run" / "run.json").read_text())
    assert header["outcome"] == "completed"
    assert len(header["steps"]) == header["steps_total"]
    assert header["software_version"] not in ("", "unknown")  # the installed distribution's
