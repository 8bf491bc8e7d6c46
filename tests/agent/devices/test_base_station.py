"""TinyOsBaseStation over real ptys: hand-made frames, and the SimBaseStation with faults."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from agent.devices import tinyos, wimu_packet
from agent.devices.base_station import TinyOsBaseStation
from agent.devices.interfaces import DeviceError, DeviceUnplugged
from agent.sim.base_station import SimBaseStation
from agent.sim.clock import SimClock
from agent.sim.motion import TableMotion
from agent.sim.pty import PtyDevice
from agent.sim.wimu import SensorModel, UnitTruth, kinematics
from app.contracts.channels import CHANNEL_NAMES
from app.contracts.orientation import Mount
from tests.processes import wait_until

CODES = [10, -20, 256, 2211, 2300, 2100, 2212, 2200, 2250, 600, -100, -500, 1229]
READER_REASONS = {"crc", "short", "escape", "overlong", "protocol", "dispatch", "length",
                  "am_type", "lost"}


def frame(seq, codes=CODES, unit_id=7, am_type=wimu_packet.WIMU_AM_TYPE, token=None,
          payload=None):
    payload = wimu_packet.encode_payload(unit_id, seq, codes) if payload is None else payload
    return tinyos.encode_frame(tinyos.build_packet(payload, am_type, src=unit_id, token=token))


def read_until(reader, n_samples, timeout_s=5.0):
    samples, deadline = [], time.monotonic() + timeout_s
    while len(samples) < n_samples and time.monotonic() < deadline:
        samples += reader.read_samples(0.1)
    return samples


def drain(reader):
    samples = []
    while True:
        got = reader.read_samples(0.3)
        if not got:
            return samples
        samples += got


@pytest.fixture
def pty():
    device = PtyDevice()
    yield device
    device.unplug()


@pytest.fixture
def reader(pty):
    station = TinyOsBaseStation(pty.path)
    yield station
    station.close()


def test_reads_hand_made_frames_and_counts_every_reason(pty, reader):
    bad_crc = bytearray(frame(2))
    bad_crc[12] ^= 0xFF
    out_of_range = list(CODES)
    out_of_range[CHANNEL_NAMES.index("gyro_y_440")] = 4096
    pty.write(b"".join([
        frame(0), frame(1), bytes(bad_crc), frame(3, codes=out_of_range),
        frame(4, am_type=0x06), frame(5, payload=b"\x00" * 12),
        frame(9),                                    # 6..8 never sent
    ]))
    samples = read_until(reader, 3)
    assert [s.sequence for s in samples] == [0, 1, 9]
    assert samples[0].unit_id == 7 and samples[0].codes.tolist() == CODES
    assert reader.counts.accepted == 3
    # 2 failed its CRC and 4, 5 were not IMU packets: their sequence numbers were never
    # read, so they count as lost along with 6..8; 3 was read, then range-rejected.
    assert reader.counts.rejected == {"crc": 1, "range:gyro_y_440": 1, "am_type": 1,
                                      "length": 1, "lost": 6}


def test_packet_with_ack_is_acknowledged(pty, reader):
    pty.write(frame(0, token=0x5A))
    assert [s.sequence for s in read_until(reader, 1)] == [0]
    ack = b""
    deadline = time.monotonic() + 2.0
    while len(ack) < 6 and time.monotonic() < deadline:
        ack += pty.read(timeout_s=0.1)
    assert ack == tinyos.encode_ack(0x5A)


def test_sequence_wrap_is_not_a_loss(pty, reader):
    pty.write(frame(65534) + frame(65535) + frame(0) + frame(2))
    assert [s.sequence for s in read_until(reader, 4)] == [65534, 65535, 0, 2]
    assert reader.counts.rejected == {"lost": 1}


def test_read_samples_returns_empty_on_a_quiet_line(reader):
    assert reader.read_samples(0.05) == []


def test_unopenable_port_is_a_clear_device_error(tmp_path):
    with pytest.raises(DeviceError, match="cannot open base station port"):
        TinyOsBaseStation(str(tmp_path / "no-such-tty"))


def test_closing_the_pty_raises_device_unplugged(pty, reader):
    pty.write(frame(0))
    read_until(reader, 1)
    pty.unplug()
    with pytest.raises(DeviceUnplugged, match="went away"):
        for _ in range(50):
            reader.read_samples(0.05)


# --- the simulator behind the pty -----------------------------------------------------

class Rig:
    # The reader of a loaded CI machine can stall for longer than a real FIFO would wait
    # (then bytes drop mid-frame and show as CRC failures, which these tests are not about):
    # the simulated FIFO waits for it instead.
    FIFO_WAIT_S = 10.0

    def __init__(self, pty, rate_dps=100.0, time_scale=50.0, seed=3):
        self.clock = SimClock(time_scale)
        self.motion = TableMotion(self.clock)
        self.motion.command_rate(rate_dps, ramp=False)
        self.truth = UnitTruth.from_seed(seed)
        self.sim = SimBaseStation(pty, self.clock, self.motion, self.truth, Mount.parse("+z"),
                                  seed=seed, fifo_wait_s=self.FIFO_WAIT_S)
        self.reader = TinyOsBaseStation(pty.path)

    def run(self, n_samples):
        self.sim.start()
        samples = read_until(self.reader, n_samples)
        # The simulator's last write may wait on the FIFO: keep reading while it stops.
        stopping = threading.Thread(target=self.sim.stop)
        stopping.start()
        samples += drain(self.reader)
        stopping.join()
        return samples + drain(self.reader)

    def span(self, samples):
        return samples[-1].sequence - samples[0].sequence + 1


@pytest.fixture
def rig(pty):
    made = []

    def make(**kwargs):
        made.append(Rig(pty, **kwargs))
        return made[-1]

    yield make
    for r in made:
        r.sim.stop()
        r.reader.close()


def test_clean_stream_is_contiguous_and_matches_the_truth(rig):
    r = rig(rate_dps=100.0)
    samples = r.run(2000)
    assert len(samples) >= 2000
    assert r.reader.counts.rejected == {}
    assert r.reader.counts.accepted == len(samples) == r.sim.fault_counts["sent"]
    sequences = np.array([s.sequence for s in samples])
    assert np.all(np.diff(sequences) % 65536 == 1)
    assert all(s.unit_id == r.truth.unit_id for s in samples)
    codes = np.array([s.codes for s in samples])
    model = SensorModel(r.truth, 200.0, seed=0)
    omega, force, field = kinematics(Mount.parse("+z"), 0.0, 0.0, [0.0], [100.0], [0.0])
    temp = r.truth.temperature_degC(samples[len(samples) // 2].sequence / 200.0)
    expected = model.expected_codes(omega, force, field, temp)[0]
    col = CHANNEL_NAMES.index("gyro_z_440")
    # The table's ripple and the bias walk are small beside 100 deg/s * 3.7 lsb/(deg/s).
    assert codes[:, col].mean() == pytest.approx(expected[col], abs=3.0)


def test_dropped_packets_are_counted_as_lost(rig):
    r = rig()
    r.sim.set_faults(drop_p=0.05)
    samples = r.run(2000)
    counts = r.reader.counts
    assert set(counts.rejected) == {"lost"}
    assert counts.accepted + counts.rejected["lost"] == r.span(samples)
    assert 0 < counts.rejected["lost"] <= r.sim.fault_counts["dropped"]


def test_out_of_range_packets_are_discarded_by_reason(rig):
    r = rig()
    r.sim.set_faults(out_of_range_p=0.05)
    samples = r.run(2000)
    rejected = r.reader.counts.rejected
    assert set(rejected) <= {f"range:{name}" for name in CHANNEL_NAMES}
    assert sum(rejected.values()) == r.sim.fault_counts["out_of_range"] > 0
    assert len(rejected) > 3
    codes = np.array([s.codes for s in samples])
    assert np.all((codes >= wimu_packet.CODE_MIN) & (codes <= wimu_packet.CODE_MAX))


def test_corrupted_bytes_never_reach_the_samples(rig):
    r = rig()
    r.sim.set_faults(corrupt_p=0.05)
    samples = r.run(2000)
    counts = r.reader.counts
    assert set(counts.rejected) <= READER_REASONS | {f"range:{n}" for n in CHANNEL_NAMES}
    assert counts.rejected.get("crc", 0) > 0
    ranged = sum(v for k, v in counts.rejected.items() if k.startswith("range:"))
    assert counts.accepted + ranged + counts.rejected["lost"] == r.span(samples)
    # A corrupted frame is lost, never accepted: the lost count covers every corruption
    # inside the received span (a hit flag can merge two frames into one CRC failure).
    assert counts.rejected["lost"] <= r.sim.fault_counts["corrupted"] + 1


def test_glitches_pass_the_packet_check(rig):
    r = rig(rate_dps=0.0)
    r.sim.set_faults(glitch_p=0.02)
    samples = r.run(2000)
    assert r.reader.counts.rejected == {}
    codes = np.array([s.codes for s in samples])
    col = CHANNEL_NAMES.index("gyro_x_440")
    wild = np.abs(codes[:, col] - np.median(codes[:, col])) > 100
    assert r.sim.fault_counts["glitched"] > 0 and wild.any()


def test_fault_probabilities_are_checked(rig):
    r = rig()
    with pytest.raises(ValueError, match="probability in 0..1"):
        r.sim.set_faults(drop_p=1.5)
    r.sim.set_faults(drop_p=0.1)
    r.sim.set_faults(glitch_p=0.2)
    assert (r.sim.faults.drop_p, r.sim.faults.glitch_p) == (0.1, 0.2)


def test_high_time_scale_streams_in_chunks_without_loss(rig):
    r = rig(time_scale=100.0)
    samples = r.run(6000)
    # However late the simulator's thread wakes, it generates every sample due: none lost.
    assert r.reader.counts.rejected.get("lost", 0) == 0
    assert r.reader.counts.accepted == len(samples) >= 6000


def test_a_host_that_stops_reading_overflows_the_fifo_and_no_torn_frame_gets_through(pty):
    clock = SimClock(50.0)
    motion = TableMotion(clock)
    truth = UnitTruth.from_seed(3)
    sim = SimBaseStation(pty, clock, motion, truth, Mount.parse("+z"), seed=3)
    reader = TinyOsBaseStation(pty.path)
    try:
        sim.start()
        # Nobody reads: the pty fills, and the FIFO drops bytes mid-frame.
        wait_until(lambda: sim.fault_counts["overflow_bytes"] > 0, 30.0, "a FIFO overflow")
        samples = read_until(reader, 2000)  # the buffered start, a gap, then the stream
        sim.stop()
        samples += drain(reader)
    finally:
        sim.stop()
        reader.close()
    assert samples
    assert reader.counts.rejected.get("lost", 0) > 0
    assert set(reader.counts.rejected) <= READER_REASONS
    sequences = [s.sequence for s in samples]
    assert sequences == sorted(sequences)
    codes = np.array([s.codes for s in samples])
    assert np.all((codes >= wimu_packet.CODE_MIN) & (codes <= wimu_packet.CODE_MAX))


def test_sim_unplug_raises_device_unplugged(rig):
    r = rig()
    r.sim.start()
    assert read_until(r.reader, 50)
    r.sim.unplug()
    with pytest.raises(DeviceUnplugged):
        for _ in range(50):
            r.reader.read_samples(0.05)
