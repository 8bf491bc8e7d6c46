"""SimTurntable over a real pty: the MicroLYNX dialect byte by byte, and the stored programs."""
from __future__ import annotations

import math
import time

import pytest
import serial

from agent.devices.interfaces import DeviceError
from agent.devices.interfaces import TestState as State
from agent.devices.microlynx import MicroLynx
from agent.sim.clock import SimClock
from agent.sim.motion import TableMotion
from agent.sim.pty import PtyDevice
from agent.sim.turntable import MICROSTEPS_PER_REV, SimTurntable

END_STATES = (State.DONE, State.ESTOP, State.ABORT)


@pytest.fixture
def clock() -> SimClock:
    return SimClock(time_scale=200.0)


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
def port(sim):
    with serial.Serial(sim.pty.path, timeout=0.05) as port:
        yield port


@pytest.fixture
def driver(sim):
    controller = MicroLynx(sim.pty.path, answer_timeout_s=5.0)
    controller.open()
    yield controller
    controller.close()


def read_until(port: serial.Serial, terminator: bytes, timeout_s: float = 5.0) -> bytes:
    data = b""
    deadline_s = time.monotonic() + timeout_s
    while not data.endswith(terminator):
        assert time.monotonic() < deadline_s, f"no {terminator!r} after {data!r}"
        data += port.read(port.in_waiting or 1)
    return data


def send(port: serial.Serial, line: str, terminator: bytes = b">") -> bytes:
    port.write(line.encode() + b"\r")
    return read_until(port, terminator)


def run_to_end(driver: MicroLynx, timeout_s: float = 10.0) -> list[tuple]:
    """Every status until the program's last line, as (status, position_deg)."""
    statuses = []
    while True:
        status = driver.read_status(timeout_s)
        assert status is not None, f"no status within {timeout_s} s after {statuses[-3:]}"
        statuses.append((status, driver.position_deg))
        if status.state in END_STATES:
            return statuses


def steps_of(statuses) -> list[float]:
    """Commanded rate of each step, in order, from the STEPEND lines."""
    return [s.commanded_rate_dps for s, _ in statuses if s.state is State.STEP_END]


def test_power_up_banner_then_prompt(clock, motion):
    pty = PtyDevice()
    with serial.Serial(pty.path, timeout=0.05) as port:
        table = SimTurntable(pty, motion, clock, serial_number="LAB-7")
        table.start()
        try:
            assert read_until(port, b">") == b"VER = 1.552 SER = LAB-7\r\n>"
        finally:
            table.stop()
            pty.unplug()


def test_echo_value_blank_line_prompt(port):
    assert send(port, "PRINT POS") == b"PRINT POS\r\n0\r\n\r\n>"
    assert send(port, "PRINT MVG") == b"PRINT MVG\r\nFALSE\r\n\r\n>"
    assert send(port, 'PRINT "ver ",VER," ser ",SER') == (
        b'PRINT "ver ",VER," ser ",SER\r\nver 1.552 ser NSC1S-0001\r\n\r\n>'
    )
    assert send(port, "ACCL=2000") == b"ACCL=2000\r\n>"
    assert send(port, "PRINT ACCL") == b"PRINT ACCL\r\n2000\r\n\r\n>"


def test_error_code_persists_until_cleared(port):
    assert send(port, "FROB 3", b"?") == b"FROB 3\r\n?"
    for _ in range(2):
        assert send(port, "PRINT ERROR").split(b"\r\n")[1] == b"4013"
    assert send(port, "PRINT ERR").split(b"\r\n")[1] == b"TRUE"
    assert send(port, "PRINT NOSUCH", b"?").endswith(b"?")
    assert send(port, "PRINT ERROR").split(b"\r\n")[1] == b"5001"
    assert send(port, "ERROR = 0") == b"ERROR = 0\r\n>"
    assert send(port, "PRINT ERROR").split(b"\r\n")[1] == b"0"
    assert send(port, "ACCL = 0", b"?").endswith(b"?")
    assert send(port, "PRINT ERROR").split(b"\r\n")[1] == b"9001"


def test_echo_modes(port):
    assert send(port, "ECHO=1") == b"ECHO=1\r\n>"  # the reply comes before the mode changes
    assert send(port, "PRINT VEL") == b"0\r\n\r\n>"
    port.write(b"ECHO=2\r")
    port.write(b"SLEW 0\r")  # no echo, no prompt in ECHO = 2
    port.write(b"PRINT ECHO\r")
    assert read_until(port, b"\r\n\r\n") == b"2\r\n\r\n"
    assert send(port, "ECHO=0") == b">"
    assert send(port, "PRINT ECHO") == b"PRINT ECHO\r\n0\r\n\r\n>"


def test_slew_ramps_and_esc_stops(port, motion, clock):
    send(port, "SLEW 720")
    # The ramp is planned (at x200 a loaded machine may be past it by the time we look).
    assert motion.is_accelerating(motion.arrival_s() - 1e-3)
    assert send(port, "PRINT MVG").split(b"\r\n")[1] == b"TRUE"
    port.write(b"\x1b")
    assert read_until(port, b">") == b"#\r\n>"
    clock.sleep(motion.arrival_s() + motion.settle_time_s - clock.now_s())
    assert motion.settled(clock.now_s())
    assert motion.state_at(clock.now_s()).rate_dps == pytest.approx(0.0, abs=0.05)
    assert send(port, "PRINT MVG").split(b"\r\n")[1] == b"FALSE"


def test_slew_without_ramp_and_sstp(port, motion, clock):
    send(port, "SLEW 100,1")
    assert not motion.is_accelerating(clock.now_s())
    assert motion.state_at(clock.now_s() + 1.0).rate_dps == pytest.approx(100.0, abs=0.1)
    send(port, "SSTP")
    assert motion.is_accelerating(motion.arrival_s() - 1e-3)


def test_mova_movr_and_pos_frame(port, motion, clock):
    send(port, "POS = 100")
    send(port, "VM = 180")
    send(port, "MOVA 190")  # 90 degrees of travel
    clock.sleep(motion.arrival_s() - clock.now_s() + 0.05)
    assert motion.state_at(clock.now_s()).angle_deg == pytest.approx(90.0)
    assert send(port, "PRINT POS").split(b"\r\n")[1] == b"190"
    send(port, "MOVR -45")
    clock.sleep(motion.arrival_s() - clock.now_s() + 0.05)
    assert send(port, "PRINT POS").split(b"\r\n")[1] == b"145"


def test_munit_converts_user_units(port, motion, clock):
    send(port, f"MUNIT = {MICROSTEPS_PER_REV}")  # one unit = one revolution
    send(port, "SLEW 2")
    clock.sleep(motion.arrival_s() - clock.now_s() + 1.0)
    assert motion.state_at(clock.now_s()).rate_dps == pytest.approx(720.0, abs=0.1)
    assert float(send(port, "PRINT VEL").split(b"\r\n")[1]) == pytest.approx(2.0, abs=1e-3)


HOP = ["LBL hop", "PT = 0", "K = 0", "STEP = 0", "CMD = 50", "DWL = 0.5", "CALL WRSTEP",
       "STEP = 1", "CMD = 0", "DWL = 0.5", "CALL WRSTEP", "BR WDONE"]


def test_program_entry_list_and_label_start(port, sim):
    assert send(port, "PGM 1000").endswith(b">")
    for line in HOP[:4]:
        assert send(port, line).endswith(b">")
    assert send(port, "FROB", b"?").endswith(b"?")  # still in program mode: not a program line
    for line in HOP[4:]:
        assert send(port, "  " + line + "   ' comments are not stored").endswith(b">")
    assert send(port, "PGM").endswith(b">")
    listing = send(port, "LIST hop").split(b"\r\n")[1:-2]
    assert listing == [line.encode() for line in HOP]
    port.write(b"hop\r")  # typing the label runs it
    output = read_until(port, b"\r\n", timeout_s=10.0)
    # Wait on the program's own last line, never a fixed time: the CI box may be slow.
    while b" DONE " not in output:
        output += read_until(port, b"\r\n", timeout_s=10.0)
    assert output.startswith(b"hop\r\n>ST ")
    states = [line.split()[5] for line in output.decode().split("\r\n") if line.startswith("ST ")]
    assert states[0] == "RUN" and states.count("STEPEND") == 2 and states[-1] == "DONE"


def error_after(port, line: str) -> bytes:
    """Send a line the controller must refuse; return PRINT ERROR's code and clear it."""
    assert send(port, line, b"?").endswith(b"?"), line
    code = send(port, "PRINT ERROR").split(b"\r\n")[1]
    send(port, "ERROR = 0")
    return code


def entry_error(port, line: str) -> bytes:
    """Enter `line` in a program block; return the code it was refused with (read after
    leaving program mode, where PRINT ERROR would be a program line)."""
    send(port, "PGM 100")
    send(port, "LBL broken")
    assert send(port, line, b"?").endswith(b"?"), line
    send(port, "PGM")
    code = send(port, "PRINT ERROR").split(b"\r\n")[1]
    send(port, "ERROR = 0")
    return code


def test_the_dialect_refuses_with_its_error_codes(port, sim):
    assert error_after(port, "FROB 3") == b"4013"           # unknown keyword
    assert error_after(port, "SLEW 10 +") == b"4013"        # malformed expression
    assert error_after(port, "PRINT NOSUCH") == b"5001"     # bad variable
    assert error_after(port, "VEL = 3") == b"5001"          # read-only
    assert error_after(port, "DELAY 100") == b"4013"        # only in a program
    assert entry_error(port, "FROB 3") == b"4013"           # unknown keyword in a program
    assert entry_error(port, "NOSUCH = 1") == b"5001"       # undeclared variable
    assert entry_error(port, "LBL WTICK") == b"8004"        # the library has that label
    assert entry_error(port, "EXEC quick") == b"4013"       # typed only, never stored
    send(port, "PGM 100")
    assert send(port, "SLEW 10", b"?").endswith(b"?")       # a block starts with LBL
    send(port, "LBL broken")
    send(port, "BR NOWHERE")
    send(port, "PGM")
    assert error_after(port, "EXEC broken") == b"8003"      # undefined label
    assert error_after(port, "EXEC nosuch") == b"8001"      # no such program
    assert error_after(port, "LIST nosuch") == b"8001"


def test_runtime_fault_stops_the_program_with_its_code(driver):
    driver.upload(["LBL div0", "X = 1 / STEP", "PRINT \"not reached\""])
    driver.command("STEP = 0")
    driver.start_program("div0")
    assert driver.read_status(0.5) is None
    assert driver.print_value("ERROR") == "9001"


def test_exec_errors(port, sim):
    assert error_after(port, "EXEC nosuch") == b"8001"
    for line in ("PGM 100", "LBL forever", "DELAY 1000", "BR forever", "PGM"):
        send(port, line)
    send(port, "EXEC forever")
    assert error_after(port, "EXEC quick") == b"8002"  # one program at a time
    assert error_after(port, "PGM 100") == b"8002"     # no entry while it runs
    port.write(b"\x1b")
    read_until(port, b"#\r\n>")


def test_acctst_refuses_a_bad_radius_by_its_own_abort(driver):
    driver.command("RADIUS = 0")
    driver.start_program("acctst")
    assert run_to_end(driver)[-1][0].state is State.ABORT


PROGRAM_STEPS = {
    "quick": [0.0, -300.0, -200.0, -100.0, 100.0, 200.0, 300.0, 0.0],
    "gyrfine": [0.0] + [float(r) for r in range(-500, 501, 25)] + [0.0],
    "gyrtst2p": [0.0] + [float(r) for r in range(-2500, 2501, 100) if r != 0] + [0.0],
}


@pytest.mark.parametrize("name", PROGRAM_STEPS)
def test_rate_programs_run_to_done(driver, name):
    driver.start_program(name)
    statuses = run_to_end(driver, timeout_s=10.0)
    expected = PROGRAM_STEPS[name]
    assert statuses[-1][0].state is State.DONE
    assert steps_of(statuses) == expected
    assert len(expected) == {"quick": 8, "gyrfine": 43, "gyrtst2p": 52}[name]
    for status, _ in statuses:
        if status.state is State.STEP_END:
            assert not status.accelerating
            assert status.rate_dps == pytest.approx(status.commanded_rate_dps, abs=0.1)
    # Within a step the flag only ever drops; a ramp of >= 1 s (>= 2 status periods) shows it.
    for index, rate in enumerate(expected):
        flags = [s.accelerating for s, _ in statuses if s.step_index == index]
        assert flags == sorted(flags, reverse=True)
        change_dps = abs(rate - (expected[index - 1] if index else 0.0))
        if change_dps >= 1000.0:
            assert any(flags)
        if change_dps == 0.0:
            assert not any(flags)
    assert abs(statuses[-1][0].rate_dps) < 0.1


def test_acctst_reaches_gmax_at_radius(driver):
    driver.command("RADIUS = 0.2")
    driver.start_program("acctst")
    rates = steps_of(run_to_end(driver))
    top_dps = math.degrees(math.sqrt(2.5 * 9.80665 / 0.2))
    assert len(rates) == 22 and rates[0] == rates[-1] == 0.0
    assert all(0 < a < b for a, b in zip(rates[1:-2], rates[2:-1], strict=True))
    assert rates[-2] == pytest.approx(top_dps, abs=1e-3)
    centripetal_g = [math.radians(r) ** 2 * 0.2 / 9.80665 for r in rates[1:-1]]
    assert centripetal_g[0] == pytest.approx(0.125, abs=1e-3)  # equally spaced in g


def test_azimuth_reports_stop_positions(driver):
    driver.command("POS = 0")
    driver.start_program("azimuth")
    statuses = run_to_end(driver)
    stops = [pos for status, pos in statuses if status.state is State.STEP_END]
    assert stops == pytest.approx([0.0, 180.0, 0.0, 360.0, 180.0, 0.0], abs=1e-3)
    assert statuses[-1][0].state is State.DONE
    assert max(abs(s.rate_dps) for s, _ in statuses) <= 90.0 + 1e-6


def test_estop_mid_program(driver, sim, motion, clock):
    driver.start_program("gyrtst2p")
    while (status := driver.read_status(10.0)).step_index < 3:
        assert status.state is State.RUN or status.state is State.STEP_END
    sim.press_estop()
    statuses = run_to_end(driver)
    last = statuses[-1][0]
    # The program sees the input at its next 10 ms tick; the lines read may lag the table.
    assert last.state is State.ESTOP and last.estop and last.step_index >= 3
    clock.sleep(motion.arrival_s() - clock.now_s() + 0.5)
    assert motion.state_at(clock.now_s()).rate_dps == pytest.approx(0.0, abs=0.05)
    assert driver.read_status(0.2) is None  # the program has ended
    with pytest.raises(DeviceError, match="6003"):
        driver.start_program("quick")
    sim.release_estop()
    driver.start_program("quick")
    assert run_to_end(driver)[-1][0].state is State.DONE


def test_stall_aborts_with_7001(driver, sim):
    driver.start_program("quick")
    driver.read_status(10.0)
    sim.stall()
    assert run_to_end(driver)[-1][0].state is State.ABORT
    assert driver.print_value("ERROR") == "7001"
