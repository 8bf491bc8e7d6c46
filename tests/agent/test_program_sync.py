"""Uploading and verifying the controller's programs; the capture refusing one that differs."""
from __future__ import annotations

import time

import pytest

from agent.devices.interfaces import DeviceError
from agent.devices.microlynx import MicroLynx
from agent.program_sync import ProgramMismatch, check_program, check_programs, upload_programs
from agent.programs import listing, read_source, stored_program
from agent.sim.clock import SimClock
from agent.sim.motion import TableMotion
from agent.sim.pty import PtyDevice
from agent.sim.turntable import SimTurntable
from app.cli import main
from app.contracts.profiles import PROFILES
from app.contracts.rundir import read_run_dir
from tests.agent.test_capture import Bench


@pytest.fixture
def empty_controller():
    """A controller fresh from the factory: no variables, no programs."""
    clock = SimClock(time_scale=50.0)
    pty = PtyDevice()
    table = SimTurntable(pty, TableMotion(clock), clock, stored_programs=False)
    table.start()
    yield table
    table.stop()
    pty.unplug()


@pytest.fixture
def driver(empty_controller):
    controller = MicroLynx(empty_controller.pty.path, answer_timeout_s=5.0)
    controller.open()
    yield controller
    controller.close()


def test_upload_then_every_program_checks(driver):
    assert all("is not on the controller" in problem
               for problem in check_programs(driver).values())
    labels = upload_programs(driver)
    assert labels[0] == "WIMULIB" and {p.program for p in PROFILES.values()} <= set(labels)
    assert check_programs(driver) == {label: None for label in labels[1:]}
    assert driver.listing("quick") == listing(read_source("quick.mxt"))
    driver.start_program("quick")
    while (status := driver.read_status(5.0)) is not None and status.state.value == "RUN":
        pass
    assert driver.program_version == ("quick", stored_program("quick").version)


def test_a_differing_program_is_named_with_its_line(driver):
    upload_programs(driver)
    lines = listing(read_source("quick.mxt"))
    changed = [line.replace("DWL = 2", "DWL = 20") for line in lines]
    driver.upload(changed)
    line_number = next(i for i, (a, b) in enumerate(zip(lines, changed, strict=True), 1)
                       if a != b)
    with pytest.raises(ProgramMismatch, match=f"quick .* at line {line_number}: expected "
                                              "'DWL = 2', the controller has 'DWL = 20'"):
        check_program(driver, "quick")
    driver.upload(lines[:-1])
    with pytest.raises(ProgramMismatch,
                       match=f"has {len(lines) - 1} lines, the repository's {len(lines)}"):
        check_program(driver, "quick")
    driver.upload(lines)
    assert check_program(driver, "quick").version == stored_program("quick").version
    # The library is checked too: every program CALLs it.
    library = listing(read_source("wimulib.mxt"))
    driver.upload([line.replace("DELAY 10", "DELAY 11") for line in library])
    with pytest.raises(ProgramMismatch, match="program WIMULIB"):
        check_program(driver, "quick")


def test_programs_command_uploads_and_checks(empty_controller, capsys):
    path = empty_controller.pty.path
    assert main(["programs", "--turntable", path]) == 1
    assert "DIFFERS quick: program WIMULIB is not on the controller" in capsys.readouterr().out
    assert main(["programs", "--turntable", path, "--upload"]) == 0
    out = capsys.readouterr().out
    assert f"ok gyrtst2p {stored_program('gyrtst2p').version}" in out
    assert main(["programs", "--turntable", "/dev/nonexistent-port"]) == 2


@pytest.fixture
def rig():
    bench = Bench()
    yield bench
    bench.close()


def test_capture_refuses_a_profile_whose_program_differs(rig, tmp_path):
    lines = listing(read_source("quick.mxt"))
    rig.turntable.upload([line.replace("CMD = -300", "CMD = -310") for line in lines])
    result = rig.capture(tmp_path / "run").run()
    assert result.outcome == "error" and result.steps == 0
    assert "program quick on the controller differs" in result.reason
    assert read_run_dir(tmp_path / "run").header["reason"] == result.reason
    assert rig.table_comes_to_rest()
    with pytest.raises(DeviceError, match="8001"):
        rig.turntable.listing("nosuch")


def test_controller_printing_nothing_but_prompts_ends_within_2_s(rig, tmp_path):
    rig.station.turntable.mute = True
    started_s = time.monotonic()
    result = rig.capture(tmp_path / "run").run()
    elapsed_s = time.monotonic() - started_s
    assert result.outcome == "error"
    assert result.reason.startswith("turntable controller silent: no status line for 1.5 s")
    assert elapsed_s < 2.0 + 1.0  # the 1.5 s time-out, the stop and the teardown
    assert rig.table_comes_to_rest()
