"""MicroLynx driver against the simulated controller on a real pty: exchange, errors, faults."""
from __future__ import annotations

import math

import pytest
import serial

from agent.devices.interfaces import DeviceError, DeviceUnplugged
from agent.devices.interfaces import TestState as State
from agent.devices.microlynx import MicroLynx, error_meaning, parse_status
from agent.sim.clock import SimClock
from agent.sim.motion import TableMotion
from agent.sim.pty import PtyDevice
from agent.sim.turntable import SimTurntable

END_STATES = (State.DONE, State.ESTOP, State.ABORT)


@pytest.fixture
def clock() -> SimClock:
    return SimClock(time_scale=100.0)


@pytest.fixture
def motion(clock: SimClock) -> TableMotion:
    return TableMotion(clock)


@pytest.fixture
def sim(clock, motion):
    pty = PtyDevice()
    table = SimTurntable(pty, motion, clock)
    table.start()
    yield table
    table.stop()
    pty.unplug()


@pytest.fixture
def driver(sim):
    controller = MicroLynx(sim.pty.path, answer_timeout_s=1.0)
    controller.open()
    yield controller
    controller.close()


def run_to_end(driver: MicroLynx) -> list:
    statuses = []
    while not statuses or statuses[-1].state not in END_STATES:
        status = driver.read_status(10.0)
        assert status is not None, f"no status after {statuses[-3:]}"
        statuses.append(status)
    return statuses


def test_open_returns_banner_and_sets_full_duplex(sim):
    controller = MicroLynx(sim.pty.path)
    try:
        assert controller.open() == "VER = 1.552 SER = NSC1S-0001"
        assert controller.print_value("ECHO") == "0"
    finally:
        controller.close()


def test_open_recovers_a_controller_left_in_echo_2(sim):
    with serial.Serial(sim.pty.path) as terminal:
        terminal.write(b"ECHO=2\r")  # replies only to PRINT and LIST from now on
    again = MicroLynx(sim.pty.path, answer_timeout_s=1.0)
    assert again.open().startswith("VER = 1.552")
    again.close()


def test_command_strips_echo_and_blank_lines(driver):
    assert driver.command("PRINT POS") == ["0"]
    assert driver.command("ACCL = 1500") == []
    assert driver.print_value("ACCL") == "1500"
    assert driver.print_value("MVG") == "FALSE"


def test_error_raises_with_code_and_meaning_then_is_cleared(driver):
    with pytest.raises(DeviceError, match=r"'FROB 1'.*error 4013 \(unacceptable command\)"):
        driver.command("FROB 1")
    assert driver.print_value("ERROR") == "0"
    with pytest.raises(DeviceError, match="5001"):
        driver.print_value("NOSUCH")
    with pytest.raises(DeviceError, match="8001 .program label not found"):
        driver.start_program("nosuch")
    with pytest.raises(DeviceError, match="expected a program label"):
        driver.start_program("bad name!")


def test_error_meanings_fall_back_to_the_thousands_group():
    assert error_meaning(7001) == "stall detected"
    assert error_meaning(6042) == "motion error"
    assert error_meaning(123) == "unknown error"


@pytest.mark.parametrize(
    "line",
    [
        "ST 1.0 1 0 0 RUN",                     # too few fields
        "ST 1.0 2 0 0 RUN 1.0 0.0",             # accel flag not 0/1
        "ST 1.0 1 -1 0 RUN 1.0 0.0",            # negative step
        "ST 1.0 1 0 0 WALK 1.0 0.0",            # unknown state
        "ST nan 1 0 0 RUN 1.0 0.0",             # not finite
        "ST 1.0 1 0 0 RUN 1.0 0.0 -0.5",        # program time before the program
        "ST 1.0 1 0 0 RUN 1.0 0.0 inf",         # program time not finite
        "ST 1.0 1 0 0 RUN 1.0 0.0 1.0 2.0",     # too many fields
        "XX 1.0 1 0 0 RUN 1.0 0.0",
    ],
)
def test_parse_status_refuses_malformed_lines(line):
    assert parse_status(line) is None


def test_parse_status_reads_every_field():
    status, pos_deg = parse_status("ST -99.970 1 3 0 STEPEND -100.000 -1007.740")
    assert (status.rate_dps, status.accelerating, status.step_index, status.estop) == (
        -99.97, True, 3, False,
    )
    assert status.state is State.STEP_END and status.commanded_rate_dps == -100.0
    assert pos_deg == -1007.74
    assert status.program_time_s is None  # a program written before the time field
    status, _ = parse_status("ST -99.970 1 3 0 STEPEND -100.000 -1007.740 12.345")
    assert status.program_time_s == 12.345


def rate_program(label: str, steps: list[tuple[float, float]]) -> list[str]:
    """A test program in the dialect, stepping through (rate, dwell_s) with the library."""
    lines = [f"LBL {label}", "PT = 0", "K = 0"]
    for index, (rate, dwell_s) in enumerate(steps):
        lines += [f"STEP = {index}", f"CMD = {rate}", f"DWL = {dwell_s}", "CALL WRSTEP"]
    return lines + ["BR WDONE"]


def test_status_lines_carry_the_program_clock(driver, clock):
    driver.upload(rate_program("tick", [(0.0, 0.3), (50.0, 0.3)]))
    started_s = clock.now_s()
    driver.start_program("tick")
    statuses = run_to_end(driver)
    times_s = [s.program_time_s for s in statuses]
    assert times_s == sorted(times_s) and 0.0 <= times_s[0] <= clock.now_s() - started_s
    assert times_s[-1] <= clock.now_s() - started_s


def test_set_variable_writes_a_user_variable(driver):
    driver.set_variable("RADIUS", 0.0725)
    assert float(driver.print_value("RADIUS")) == pytest.approx(0.0725)
    with pytest.raises(DeviceError, match="variable name of 1-8"):
        driver.set_variable("RADIUS = 1; SSTP", 1.0)
    with pytest.raises(DeviceError, match="finite value"):
        driver.set_variable("RADIUS", math.nan)


def test_upload_program_and_run_it(driver):
    program = rate_program("ramp3", [(0.0, 0.5), (150.0, 1.0), (-150.0, 1.0), (0.0, 0.5)])
    driver.upload(program)
    assert driver.listing("ramp3") == program
    driver.start_program("ramp3")
    statuses = run_to_end(driver)
    assert [s.commanded_rate_dps for s in statuses if s.state is State.STEP_END] == [
        0.0, 150.0, -150.0, 0.0,
    ]
    assert statuses[-1].state is State.DONE and driver.position_deg is not None


def test_upload_refused_line_raises_with_its_code_and_leaves_program_mode(driver):
    with pytest.raises(DeviceError, match="error 4013"):
        driver.upload(["LBL bad", "FROB 3"])
    with pytest.raises(DeviceError, match="error 5001"):
        driver.upload(["LBL bad2", "NOSUCH = 1"])
    assert driver.print_value("MVG") == "FALSE"  # back in immediate mode
    with pytest.raises(DeviceError, match="program label"):
        driver.listing("waytoolongname")


def test_commands_during_a_program_keep_its_status_lines(driver):
    driver.start_program("quick")
    seen = [driver.read_status(10.0)]
    positions_deg = [float(driver.print_value("POS")) for _ in range(20)]
    assert all(math.isfinite(p) for p in positions_deg)
    statuses = seen + run_to_end(driver)
    assert statuses[-1].state is State.DONE
    steps = [s.step_index for s in statuses]
    assert steps == sorted(steps) and steps[-1] == 7
    assert driver.malformed_lines == 0


def test_stop_ends_the_program_and_the_table(driver, motion, clock):
    driver.start_program("gyrtst2p")
    while driver.read_status(10.0).step_index < 2:
        pass
    driver.stop()
    # ESC ends the program where it is: it prints nothing more (no ABORT line).
    while driver.read_status(0.3) is not None:
        pass
    clock.sleep(motion.arrival_s() + motion.settle_time_s - clock.now_s())
    assert driver.print_value("MVG") == "FALSE"
    assert motion.state_at(clock.now_s()).rate_dps == pytest.approx(0.0, abs=0.05)


def test_garbled_controller_is_counted_never_crashes(driver, sim):
    driver.upload(rate_program("long", [(0.0, 100.0), (10.0, 1.0)]))  # outlasts the garble
    driver.start_program("long")
    assert driver.read_status(10.0) is not None
    sim.garble = 1.0
    with pytest.raises(DeviceError, match="did not answer 'PRINT POS' within 0.3 s"):
        driver.command("PRINT POS", timeout_s=0.3)
    # Lines the controller sent before the noise began may still be in the pty or the
    # driver's queue (a loaded machine delays the reader); after those, nothing decodes.
    # The program prints many more than ten statuses while it dwells.
    sent_before_noise = []
    while (status := driver.read_status(0.3)) is not None:
        sent_before_noise.append(status)
        assert len(sent_before_noise) < 10, f"statuses decode through the noise: {status}"
    assert driver.malformed_lines > 0
    sim.garble = 0.0
    assert run_to_end(driver)[-1].state is State.DONE


def test_partly_garbled_lines_are_skipped(driver, sim):
    sim.garble = 0.3
    driver.start_program("quick")
    statuses = []
    while (status := driver.read_status(0.5)) is not None and status.state not in END_STATES:
        statuses.append(status)
    sim.garble = 0.0
    assert statuses and driver.malformed_lines > 0


def test_silent_controller_times_out(driver, sim):
    sim.silent = True
    with pytest.raises(DeviceError, match="did not answer 'PRINT VEL' within 0.3 s"):
        driver.command("PRINT VEL", timeout_s=0.3)
    assert driver.read_status(0.3) is None
    driver.stop()  # never raises
    sim.silent = False
    assert driver.command("PRINT ERROR") == ["0"]


def test_unplugged_port_raises_device_unplugged(driver, sim):
    driver.start_program("quick")
    sim.unplug()
    with pytest.raises(DeviceUnplugged, match="went away"):
        for _ in range(100):  # statuses already buffered come first
            driver.read_status(1.0)
    with pytest.raises(DeviceUnplugged):
        driver.command("PRINT POS")
    driver.stop()
    driver.close()


def test_missing_port_and_port_without_controller():
    with pytest.raises(DeviceError, match="cannot open turntable controller port"):
        MicroLynx("/dev/nonexistent-turntable").open()
    looped = MicroLynx("loop://", answer_timeout_s=0.3)  # our own bytes come back: no prompt
    with pytest.raises(DeviceError, match="did not answer 'ECHO = 0'"):
        looped.open()
    looped.close()


def test_spy_url_opens_the_same_controller(sim, tmp_path):
    trace = tmp_path / "trace.txt"
    controller = MicroLynx(f"spy://{sim.pty.path}?file={trace}")
    assert controller.open().startswith("VER = 1.552")
    controller.close()
    assert trace.stat().st_size > 0  # the hex-dump tracer saw the exchange


def test_a_bad_label_is_one_error_type_before_anything_is_sent(driver):
    from agent.devices.interfaces import BadProgramLabel

    for call in (driver.start_program, driver.listing):
        with pytest.raises(BadProgramLabel, match="1-8 letters/digits"):
            call("waytoolongname")
    with pytest.raises(ValueError):  # it is a ValueError too: bad input, not a device fault
        driver.start_program("9lives")


def test_the_driver_is_a_context_manager(sim):
    with MicroLynx(sim.pty.path) as controller:
        assert controller.print_value("VER") == "1.552"
    with pytest.raises(DeviceError, match="not open"):
        controller.print_value("VER")
