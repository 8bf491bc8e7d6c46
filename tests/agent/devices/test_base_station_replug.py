"""A base station pulled and plugged back in, over real ptys: the reader opened by a
/dev/serial/by-id style link reopens the port when the link comes back (pointing at a new
pty, as udev recreates it for the re-enumerated adapter) and the stream goes on; a port that
does not come back within the grace is DeviceUnplugged, saying so; a device node is never
reopened, since its name may be another device's by then."""
from __future__ import annotations

import os
import time

import pytest

from agent.devices.base_station import TinyOsBaseStation
from agent.devices.interfaces import DeviceUnplugged
from agent.devices.port_names import replug_advice, stable_names
from agent.sim.base_station import SimBaseStation
from agent.sim.clock import SimClock
from agent.sim.motion import TableMotion
from agent.sim.pty import PtyDevice
from agent.sim.wimu import UnitTruth
from app.contracts.orientation import Mount
from tests.processes import wait_until

LINK_NAME = "usb-Tyndall_WIMU_Base_Station_TB0042-if00-port0"
READ_TIMEOUT_S = 30.0  # a guard for a loaded machine; each wait ends on its event


class Unit:
    """One simulated WIMU whose base station can be plugged into a fresh pty."""

    def __init__(self, by_id_dir, seed=5, time_scale=20.0):
        self.clock = SimClock(time_scale)
        self.motion = TableMotion(self.clock)
        self.motion.command_rate(50.0, ramp=False)
        self.truth = UnitTruth.from_seed(seed)
        self.seed = seed
        self.link = by_id_dir / LINK_NAME
        self.pty: PtyDevice | None = None
        self.station: SimBaseStation | None = None

    def plug(self) -> None:
        """A new pty (a new /dev/pts/N, as a re-enumerated ttyUSB), and the by-id link swung
        onto it atomically, as udev does."""
        self.pty = PtyDevice()
        staged = self.link.with_name(self.link.name + ".new")
        os.symlink(self.pty.path, staged)
        os.replace(staged, self.link)
        self.station = SimBaseStation(self.pty, self.clock, self.motion, self.truth,
                                      Mount.parse("+z"), seed=self.seed)
        self.station.start()

    def unplug(self) -> None:
        self.station.unplug()
        self.link.unlink()  # udev removes the link with the device

    def stop(self) -> None:
        if self.station is not None:
            self.station.stop()
            self.pty.unplug()


@pytest.fixture
def unit(tmp_path):
    by_id = tmp_path / "serial" / "by-id"
    by_id.mkdir(parents=True)
    made = Unit(by_id)
    yield made
    made.stop()


def read_at_least(reader, n_samples):
    samples = []
    wait_until(lambda: samples.extend(reader.read_samples(0.1)) or len(samples) >= n_samples,
               READ_TIMEOUT_S, f"{n_samples} samples from the base station", interval_s=0)
    return samples


def test_a_replugged_base_station_is_reopened_by_its_by_id_name(unit):
    unit.plug()
    reader = TinyOsBaseStation(str(unit.link))
    try:
        before = read_at_least(reader, 200)
        unit.unplug()
        # The reader meets the dead port and keeps trying the name; nothing is read meanwhile.
        assert reader.read_samples(0.3) == []
        assert reader.reopens == 0
        unit.plug()
        after = read_at_least(reader, 200)
    finally:
        reader.close()
    assert reader.reopens == 1
    assert {s.unit_id for s in before + after} == {unit.truth.unit_id}
    # The unit kept sampling while unplugged: the stream resumes later, and every sequence
    # number never received intact is counted lost (the cut frame included), none invented.
    last_before, first_after = before[-1].sequence, after[0].sequence
    assert first_after > last_before + 1
    span = after[-1].sequence - before[0].sequence + 1
    assert reader.counts.accepted == len(before) + len(after)
    assert reader.counts.rejected["lost"] == span - reader.counts.accepted
    assert set(reader.counts.rejected) <= {"lost", "crc", "short"}


def test_a_base_station_that_stays_away_is_unplugged_after_the_grace(unit):
    unit.plug()
    reader = TinyOsBaseStation(str(unit.link), replug_grace_s=0.3)
    try:
        read_at_least(reader, 10)
        unit.unplug()
        gone_s = time.monotonic()
        with pytest.raises(DeviceUnplugged, match=r"went away .* could not be opened again "
                                                  r"within 0\.3 s"):
            wait_until(lambda: reader.read_samples(0.05) and False, READ_TIMEOUT_S,
                       "the reader to give the port up", interval_s=0)
        assert time.monotonic() - gone_s >= 0.3
    finally:
        reader.close()


def test_a_device_node_is_never_reopened_even_when_its_name_is_back(unit):
    """/dev/pts/N numbers, like /dev/ttyUSB<n>, are handed out again: the next pty made takes
    the lowest free number, so after the unplug the old name most likely is the new pty's."""
    unit.plug()
    reader = TinyOsBaseStation(unit.pty.path)  # the node itself, not the link
    try:
        read_at_least(reader, 10)
        unit.unplug()
        with pytest.raises(DeviceUnplugged, match="went away"):
            wait_until(lambda: reader.read_samples(0.05) and False, READ_TIMEOUT_S,
                       "the reader to report the unplug", interval_s=0)
        unit.plug()  # a new device, maybe under the old node's name
        with pytest.raises(DeviceUnplugged):
            reader.read_samples(0.2)
        assert reader.reopens == 0
    finally:
        reader.close()


def test_replug_advice_names_the_stable_link(tmp_path):
    pty = PtyDevice()
    try:
        by_id = tmp_path / "by-id"
        by_id.mkdir()
        (by_id / LINK_NAME).symlink_to(pty.path)
        (by_id / "usb-FTDI_other-if00-port0").symlink_to(tmp_path)
        assert stable_names(pty.path, by_id) == [by_id / LINK_NAME]
        assert stable_names(str(tmp_path / "absent"), by_id) == []
    finally:
        pty.unplug()
    advice = replug_advice("/dev/ttyUSB7", by_id)
    assert "/dev/ttyUSB7" in advice and str(by_id) in advice and "docs/deploy.md" in advice
    assert "(it is" not in advice  # no such device here, so no link points at it
    assert replug_advice(str(by_id / LINK_NAME), by_id) == ""
    assert replug_advice("socket://127.0.0.1:7000") == ""
