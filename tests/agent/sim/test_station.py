"""SimulatedStation: both devices on real ptys, fault hooks and the control socket."""
from __future__ import annotations

import time

import pytest
import serial

from agent.devices.base_station import TinyOsBaseStation
from agent.devices.interfaces import DeviceUnplugged
from agent.devices.microlynx import MicroLynx
from agent.sim.station import SimulatedStation, send_control
from agent.sim.wimu import UnitTruth
from tests.processes import wait_until


@pytest.fixture
def station():
    with SimulatedStation(UnitTruth.from_seed(4), time_scale=10.0) as sim:
        yield sim


def test_both_ports_answer_like_the_devices(station):
    turntable = MicroLynx(station.turntable_path, answer_timeout_s=1.0)
    base_station = TinyOsBaseStation(station.base_station_path)
    try:
        assert turntable.open().startswith("VER = ")
        samples = base_station.read_samples(2.0)
        assert samples and samples[0].unit_id == station.truth.unit_id
    finally:
        turntable.close()
        base_station.close()


def test_control_commands_change_the_simulation(station):
    assert station.control("estop on") == {"ok": True}
    assert station.turntable.estop_pressed
    station.control("estop off")
    assert not station.turntable.estop_pressed
    station.control("garble 0.25")
    assert station.turntable.garble == 0.25
    station.control("garble off")
    assert station.turntable.garble == 0.0
    station.control("silence on")
    assert station.turntable.silent
    station.control("faults drop=0.1 corrupt=0.01")
    faults = station.base_station.faults
    assert (faults.drop_p, faults.corrupt_p, faults.out_of_range_p) == (0.1, 0.01, 0.0)
    station.control("mount -x,+y radius=0.12")
    assert str(station.base_station.mount) == "-x,+y"
    assert station.base_station.radius_m == 0.12
    status = station.control("status")
    assert status["ok"] and status["orientation"] == "-x,+y" and status["silent"]
    assert status["packet_faults"]["drop"] == 0.1


@pytest.mark.parametrize("line, expected", [
    ("", "empty command"),
    ("estop maybe", "expected 'on' or 'off'"),
    ("faults drop=lots", "expected a number"),
    ("faults speed=2", "expected KEY=NUMBER with KEY one of drop, corrupt"),
    ("faults drop=2", "expected a probability in 0..1"),
    ("mount sideways", "expected a sign and an axis"),
    ("unplug kettle", "not a control command"),
    ("launch", "not a control command"),
])
def test_bad_control_commands_say_what_was_expected(station, line, expected):
    reply = station.control(line)
    assert reply["ok"] is False and expected in reply["error"]


def test_control_socket_serves_another_process(station, tmp_path):
    path = station.serve_control(tmp_path / "control.sock")
    base_station = TinyOsBaseStation(station.base_station_path)
    try:
        assert send_control(path, "status")["turntable"] == station.turntable_path
        assert send_control(path, "unplug base_station") == {"ok": True}
        with pytest.raises(DeviceUnplugged):
            for _ in range(50):
                base_station.read_samples(0.05)
    finally:
        base_station.close()
    assert send_control(path, "status")["unplugged"]["base_station"] is True


def _read_for(reader: TinyOsBaseStation, wall_s: float) -> list[int]:
    sequences: list[int] = []
    deadline_s = time.monotonic() + wall_s
    while time.monotonic() < deadline_s:
        sequences += [s.sequence for s in reader.read_samples(0.02)]
    return sequences


def test_the_wimus_thread_runs_the_program_so_a_starved_port_thread_never_delays_a_move():
    """The port's thread is never started here (a starved one, at the limit): the WIMU's
    thread runs the program up to each chunk it samples, so the move comes at the program's
    own time, where its clock says it is, as on the controller; once a move waited for the
    port's thread, and a step's window took in the table at rest before its ramp."""
    station = SimulatedStation(UnitTruth.from_seed(4), time_scale=10.0)
    station.base_station.start()
    try:
        with station.turntable._lock:
            for line in ("PGM 100", "LBL TMOVE", "DELAY 500", "SLEW 10", "END", "PGM",
                         "EXEC TMOVE"):
                station.turntable.controller.execute(line)
            program = station.turntable.controller.program
            assert program is not None
            move_s = program.t_s + 0.5
        wait_until(lambda: program.finished, 10.0, "the WIMU's thread to run the program")
        assert station.motion.profile_rate_dps(move_s - 1e-6) == 0.0
        assert station.motion.is_accelerating(move_s + 1e-6)
    finally:
        station.stop()


def test_unplugged_turntable_fails_the_driver_and_the_wimu_streams_on(station):
    turntable = MicroLynx(station.turntable_path, answer_timeout_s=1.0)
    reader = TinyOsBaseStation(station.base_station_path)
    try:
        turntable.open()
        station.unplug_turntable()
        with pytest.raises(DeviceUnplugged):
            for _ in range(50):
                turntable.read_status(0.05)
        _read_for(reader, 0.1)
        assert len(_read_for(reader, 0.3)) > 0.3 * 10.0 * station.base_station.sample_rate_hz / 2
    finally:
        turntable.close()
        reader.close()


def test_stop_closes_the_ports_and_the_socket(tmp_path):
    sim = SimulatedStation(UnitTruth.from_seed(5), time_scale=10.0).start()
    control = sim.serve_control()
    sim.stop()
    assert not control.exists()
    with pytest.raises((serial.SerialException, OSError)):
        serial.Serial(sim.turntable_path).read(1)
