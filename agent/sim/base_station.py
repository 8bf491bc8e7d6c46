"""The simulated WIMU + base station: table motion → sensor codes → TinyOS frames on a pty.

A thread wakes every `chunk_wall_s` of wall time and emits every sample due on the shared
SimClock (sample k at t = k / sample_rate_hz, sequence number k mod 65536), so a high time
scale yields big chunks rather than a thread that cannot keep up. However late the thread
wakes (a starved machine), it generates every sample that fell due meanwhile: a real WIMU
never pauses, and a sample the simulator never made would be a loss no fault caused. Faults
on demand: dropped packets, corrupted bytes, out-of-range codes (which the reader's range
check must reject), glitch samples (in range but wild: only the calibration's screening can
catch them), a second unit in range of the base station, silence (the base station sends
nothing, its clock runs on) and unplug (the pty closes).
"""
from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from agent.devices import tinyos, wimu_packet
from agent.sim.clock import SimClock
from agent.sim.pty import PtyDevice
from agent.sim.wimu import SensorModel, UnitTruth, kinematics
from app.contracts.orientation import Mount

_N_CHANNELS = len(wimu_packet.CODE_MIN)
# The second unit's packet counter runs this far ahead of ours: two units powered up apart.
_OTHER_UNIT_SEQUENCE_OFFSET = 20000


@dataclass(frozen=True)
class Faults:
    """Probabilities per packet (drop, corrupt, out-of-range) and per sample (glitch)."""

    drop_p: float = 0.0
    corrupt_p: float = 0.0      # one byte of the frame (flags included) replaced
    out_of_range_p: float = 0.0  # one code set above its logical range
    glitch_p: float = 0.0       # one code set to a random value inside its logical range


class SimBaseStation:
    """Streams a simulated unit's packets to `pty` (the agent opens `pty.path`).

    `fault_counts` says what the simulator did: sent, dropped, corrupted, out_of_range,
    glitched, silenced (samples generated while silent, never sent), other_unit (packets
    sent by the second unit) and overflow_bytes (dropped because the host did not take them
    within `fifo_wait_s`).
    """

    def __init__(self, pty: PtyDevice, clock: SimClock, motion, truth: UnitTruth, mount: Mount,
                 radius_m: float = 0.0, tilt_deg: float = 0.0, sample_rate_hz: float = 200.0,
                 seed: int = 0, *, am_type: int = wimu_packet.WIMU_AM_TYPE,
                 chunk_wall_s: float = 0.015, fifo_wait_s: float | None = None):
        self.pty = pty
        self.clock = clock
        self.motion = motion
        self.truth = truth
        self.mount = mount
        self.radius_m = float(radius_m)
        self.tilt_deg = float(tilt_deg)
        self.sample_rate_hz = float(sample_rate_hz)
        self.am_type = am_type
        self.chunk_wall_s = chunk_wall_s
        # How long the base station's FIFO holds bytes the host has not taken before it drops
        # them (mid-frame, as a UART overflow does: the reader then sees a CRC failure).
        self.fifo_wait_s = chunk_wall_s if fifo_wait_s is None else fifo_wait_s
        self.model = SensorModel(truth, sample_rate_hz, seed)
        # One generator per fault, drawing a fixed number of values per sample, so the
        # faults hit the same samples whatever the chunking.
        streams = np.random.SeedSequence([seed, 1]).spawn(4)
        self._drop_rng, self._corrupt_rng, self._range_rng, self._glitch_rng = (
            np.random.default_rng(s) for s in streams)
        self.faults = Faults()
        # Switches: silent = the base station sends nothing (a hung USB bridge, a dead radio
        # link); other_unit_id = a second WIMU, at rest beside the table, also heard.
        self.silent = False
        self.other_unit_id: int | None = None
        # The controller's program, run up to a time before the WIMU samples it (wired by
        # agent.sim.station): a program whose own thread runs late still moves the table at
        # the program's time, inside these samples, as the controller's timer does.
        self.before_sampling: Callable[[float], None] | None = None
        self.fault_counts = dict.fromkeys(
            ("sent", "dropped", "corrupted", "out_of_range", "glitched", "silenced",
             "other_unit", "overflow_bytes"), 0)
        self._next_index: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def set_faults(self, *, drop_p: float | None = None, corrupt_p: float | None = None,
                   out_of_range_p: float | None = None, glitch_p: float | None = None) -> None:
        """Change the given fault probabilities (0..1); the others keep their value."""
        given = {"drop_p": drop_p, "corrupt_p": corrupt_p, "out_of_range_p": out_of_range_p,
                 "glitch_p": glitch_p}
        changes = {k: float(v) for k, v in given.items() if v is not None}
        for name, p in changes.items():
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} {p!r}: expected a probability in 0..1")
        self.faults = replace(self.faults, **changes)

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("SimBaseStation already started")
        self._next_index = math.ceil(self.clock.now_s() * self.sample_rate_hz)
        self._thread = threading.Thread(target=self._run, name="sim-base-station", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop streaming (the pty stays open: its owner closes it)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()

    def unplug(self) -> None:
        """The USB cable is pulled: the pty closes under the agent."""
        self._stop.set()
        self.pty.unplug()
        self.stop()

    def _run(self) -> None:
        while not self._stop.wait(self.chunk_wall_s):
            try:
                # A base station's FIFO drops what the host does not take; it never holds
                # the radio: waiting here would send the next chunks late, as a backlog.
                self.fault_counts["overflow_bytes"] += self.pty.write(
                    self._emit_due(), timeout_s=self.fifo_wait_s)
            except (EOFError, OSError):
                return  # unplugged

    def _emit_due(self) -> bytes:
        """Generate, fault and frame every sample due on the clock; the bytes to write."""
        now_s = self.clock.now_s()
        if self.before_sampling is not None:
            self.before_sampling(now_s)
        last_due = math.floor(now_s * self.sample_rate_hz)
        first = self._next_index
        if first is None or last_due < first:
            return b""
        self._next_index = last_due + 1
        index = np.arange(first, last_due + 1)
        codes = self._codes(index / self.sample_rate_hz)
        if self.silent:
            self.fault_counts["silenced"] += index.size
            return b""
        frames = self._frames(index, codes)
        if self.other_unit_id is not None:
            frames += self._other_unit_frames(index)
        return frames

    def _codes(self, t_s: np.ndarray) -> np.ndarray:
        angle_deg, rate_dps, accel_dps2 = self.motion.sample(t_s)
        omega, force, field = kinematics(self.mount, self.radius_m, self.tilt_deg,
                                         angle_deg, rate_dps, accel_dps2)
        codes = self.model.sample(t_s, omega, force, field, self.truth.temperature_degC(t_s))
        self._glitch(codes)
        self._out_of_range(codes)
        return codes

    def _glitch(self, codes: np.ndarray) -> None:
        u = self._glitch_rng.random((codes.shape[0], 3))
        rows = np.flatnonzero(u[:, 0] < self.faults.glitch_p)
        cols = (u[rows, 1] * _N_CHANNELS).astype(int)
        lo, hi = wimu_packet.CODE_MIN[cols], wimu_packet.CODE_MAX[cols]
        codes[rows, cols] = lo + np.floor(u[rows, 2] * (hi - lo + 1)).astype(np.int32)
        self.fault_counts["glitched"] += rows.size

    def _out_of_range(self, codes: np.ndarray) -> None:
        u = self._range_rng.random((codes.shape[0], 2))
        rows = np.flatnonzero(u[:, 0] < self.faults.out_of_range_p)
        cols = (u[rows, 1] * _N_CHANNELS).astype(int)
        # Just above the logical maximum still fits every wire type (int16/uint16).
        codes[rows, cols] = wimu_packet.CODE_MAX[cols] + 1
        self.fault_counts["out_of_range"] += rows.size

    def _other_unit_frames(self, index: np.ndarray) -> bytes:
        """The second unit's packets for the same instants: noiseless, level and still."""
        if self.other_unit_id is None:
            return b""
        still = np.zeros(index.size)
        omega, force, field = kinematics(self.mount, 0.0, 0.0, still, still, still)
        codes = self.model.expected_codes(omega, force, field,
                                          self.truth.temperature_degC(index / self.sample_rate_hz))
        frames = self._encode(self.other_unit_id, index + _OTHER_UNIT_SEQUENCE_OFFSET,
                              np.rint(codes).astype(np.int32))
        self.fault_counts["other_unit"] += len(frames)
        return b"".join(frames)

    def _encode(self, unit_id: int, index: np.ndarray, codes: np.ndarray) -> list[bytes]:
        """One TinyOS frame per sample of `unit_id`."""
        payloads = wimu_packet.encode_payloads(unit_id, index & 0xFFFF, codes)
        size = wimu_packet.PAYLOAD_BYTES
        return [tinyos.encode_frame(tinyos.build_packet(payloads[i * size:(i + 1) * size],
                                                        self.am_type, src=unit_id))
                for i in range(index.shape[0])]

    def _frames(self, index: np.ndarray, codes: np.ndarray) -> bytes:
        n = index.shape[0]
        dropped = np.asarray(self._drop_rng.random(n) < self.faults.drop_p)
        corrupt = self._corrupt_rng.random((n, 3))
        frames = []
        kept_frames = self._encode(self.truth.unit_id, index[~dropped], codes[~dropped])
        for i, frame in zip(np.flatnonzero(~dropped), kept_frames, strict=True):
            if corrupt[i, 0] < self.faults.corrupt_p:
                frame = _corrupt_byte(frame, corrupt[i, 1], corrupt[i, 2])
                self.fault_counts["corrupted"] += 1
            frames.append(frame)
        self.fault_counts["dropped"] += int(dropped.sum())
        self.fault_counts["sent"] += len(frames)
        return b"".join(frames)


def _corrupt_byte(frame: bytes, where_u: float, value_u: float) -> bytes:
    position = int(where_u * len(frame))
    flipped = frame[position] ^ (1 + int(value_u * 255))  # never XOR 0: always a change
    return frame[:position] + bytes((flipped,)) + frame[position + 1:]
