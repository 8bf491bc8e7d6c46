"""The step capture: the paper's Data Gathering tool as a state machine.

Starts the controller's stored program, follows its status lines and files the WIMU's samples
into one step file per step (agent.rundir). Every step is a window of WIMU time: it opens
`settle_s` after the controller says the ramp is over and closes `settle_s` before the
controller's step-end. Time is the WIMU's own (sequence number / sample rate, unwrapped),
never wall time: the simulator's time scale makes wall time meaningless, and the WIMU's clock
is the one the samples were taken by.

Samples reach us in bursts (USB frames, the simulator's chunks), so "now" in WIMU time is not
the newest sample seen: `_DeviceClock.now_s()` extrapolates the freshest burst at the rate
the WIMU clock has been running against the wall clock. The trailing `settle_s` is dropped
because the step-end reaches us late (a 50-character status line takes 50 ms at 9600 baud)
and the next ramp starts right after it. A step is written once samples up to its window's
end have arrived.

The azimuth validation records every sample, no settle filter, one step per move-and-pause
segment, so the integral of the rate through all segments is the angle travelled.

Whatever ends the run, the table is commanded to stop and every closed step stays on disk.
The capture opens and closes no port: its caller owns the devices.
"""
from __future__ import annotations

import collections
import importlib.metadata
import math
import queue
import threading
import time
import uuid
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from agent.devices.interfaces import (CHANNELS, BaseStationReader, DeviceError, DeviceUnplugged,
                                      PacketCounts, TableStatus, TestState, TurntableController,
                                      WimuSample)
from agent.orientation import Mount
from agent.profiles import RADIUS_VARIABLE, Profile, check_radius, get_profile
from agent.rundir import RunDirWriter

_SEQUENCE_MODULO = 65536
# How long the capture waits for an event: bounds how late abort() and silence are seen.
_POLL_S = 0.05
# How long one device read waits: bounds how long stopping a pump takes at the run's end.
_PUMP_POLL_S = 0.01
# After the program's DONE, how long (wall) the last step may wait for its samples to arrive.
_FINAL_SAMPLES_WAIT_S = 1.0
# Bursts the device clock remembers (about a second of the simulator's chunks): the oldest
# and newest give the clock's rate against the wall clock, the least delayed one "now".
# Recent ones only, so a backlog read at the start is soon forgotten.
_RECENT_BURSTS = 64
# Shorter wall spans measure burst jitter rather than the clock's rate: no extrapolation.
_MIN_RATE_SPAN_WALL_S = 0.05
# Before the program starts, samples the port buffered while nobody read are discarded: a
# backlog comes in reads of many samples, the live stream in reads of a few. The minimum
# covers a device that sends its own backlog a little later (the simulator's next chunk).
_LIVE_SAMPLES_PER_READ = 8
_STALE_DRAIN_MIN_S = 0.05
_STALE_DRAIN_MAX_S = 1.0


@dataclass(frozen=True)
class CaptureRequest:
    profile: str
    device_serial: str
    orientation: str = "+z"
    radius_m: float | None = None
    operator: str = ""
    station: str = ""
    run_id: str | None = None
    device_model: str = "tyndall-imu-v3"
    settle_s: float = 0.25


@dataclass(frozen=True)
class CapturedStep:
    index: int
    commanded_rate_dps: float
    t_s: np.ndarray             # WIMU time since the run's first sample
    table_rate_dps: np.ndarray  # the rate the controller last reported when the sample came
    codes: np.ndarray           # int32, (samples, channels) in CHANNELS order
    file: Path


@dataclass(frozen=True)
class CaptureResult:
    outcome: str                # "completed" | "aborted" | "error"
    reason: str | None
    steps: int
    run_dir: Path
    counts: PacketCounts        # this run's packets only


class _RunEnded(Exception):
    """Internal: the run is over, as `outcome` ("aborted" or "error"), for `reason`."""

    def __init__(self, outcome: str, reason: str) -> None:
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason


def _utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _software_version() -> str:
    try:
        return importlib.metadata.version("wimucal")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def validate_request(request: CaptureRequest) -> tuple[Profile, Mount]:
    """The request's profile and mount; ValueError saying what was expected if it is bad."""
    profile = get_profile(request.profile)
    mount = Mount.parse(request.orientation)
    if not request.device_serial.strip():
        raise ValueError("device_serial is empty: expected the serial number on the unit")
    if not (math.isfinite(request.settle_s) and request.settle_s >= 0):
        raise ValueError(f"settle_s must be a number of seconds >= 0, got {request.settle_s!r}")
    if profile.needs_radius:
        check_radius(profile.name, request.radius_m)
    return profile, mount


class _DeviceClock:
    """WIMU time from its 16-bit packet counter (unwrapped), and an estimate of WIMU "now"."""

    def __init__(self, sample_rate_hz: float) -> None:
        self.sample_rate_hz = sample_rate_hz
        self.first_sequence: int | None = None
        self.latest_s = 0.0
        self._last_raw = 0
        self._unwrapped = 0
        self._recent: collections.deque[tuple[float, float]] = collections.deque(
            maxlen=_RECENT_BURSTS)

    def seconds(self, sequences: np.ndarray, wall_s: float) -> np.ndarray:
        """Seconds since the run's first sample for one burst of sequences, arrived at wall_s."""
        if self.first_sequence is None:
            self.first_sequence = self._last_raw = int(sequences[0])
        steps = np.diff(np.concatenate(([self._last_raw], sequences))) % _SEQUENCE_MODULO
        unwrapped = self._unwrapped + np.cumsum(steps)
        self._last_raw, self._unwrapped = int(sequences[-1]), int(unwrapped[-1])
        t_s = unwrapped / self.sample_rate_hz
        self.latest_s = float(t_s[-1])
        self._recent.append((wall_s, self.latest_s))
        return t_s

    def now_s(self, wall_s: float) -> float:
        """WIMU time at wall_s: every recent burst advanced at the clock's rate; the latest.

        A burst can only arrive after its samples were taken, so each one advanced to wall_s
        is a lower bound on the WIMU's time then; the largest is the best.
        """
        if not self._recent:
            return 0.0
        oldest_wall_s, oldest_device_s = self._recent[0]
        last_wall_s, last_device_s = self._recent[-1]
        if last_wall_s - oldest_wall_s < _MIN_RATE_SPAN_WALL_S:
            return self.latest_s
        rate = (last_device_s - oldest_device_s) / (last_wall_s - oldest_wall_s)
        return max(device_s + rate * (wall_s - burst_wall_s)
                   for burst_wall_s, device_s in self._recent)


class _Pump(threading.Thread):
    """Reads one device on its own thread and stamps what arrives with the wall time.

    Stamping on arrival, not when the capture gets round to it (a step file's fsync can
    take milliseconds), keeps the device clock's estimate of each event honest.
    """

    def __init__(self, source: str, read: Callable[[float], object],
                 events: queue.SimpleQueue) -> None:
        super().__init__(name=f"capture-{source}", daemon=True)
        self.source = source
        self.read = read
        self.events = events
        self._stopping = threading.Event()

    def run(self) -> None:
        while not self._stopping.is_set():
            try:
                item = self.read(_PUMP_POLL_S)
            except DeviceError as exc:
                self.events.put((self.source, time.monotonic(), exc))
                return
            if item:
                self.events.put((self.source, time.monotonic(), item))

    def request_stop(self) -> None:
        self._stopping.set()


class _StepWindow:
    """One step's samples: those with keep_from_s <= t < keep_until_s in WIMU time."""

    def __init__(self, index: int, commanded_rate_dps: float, keep_from_s: float | None) -> None:
        self.index = index
        self.commanded_rate_dps = commanded_rate_dps
        self.keep_from_s = keep_from_s            # None until the ramp is over
        self.keep_until_s = math.inf              # set at the step's end
        self.last_running_s = -math.inf           # WIMU time of its latest RUN status
        self._t_s: list[np.ndarray] = []
        self._rate_dps: list[np.ndarray] = []
        self._codes: list[np.ndarray] = []

    def take(self, t_s: np.ndarray, rate_dps: float, codes: np.ndarray) -> None:
        if self.keep_from_s is None:
            return
        keep = (t_s >= self.keep_from_s) & (t_s < self.keep_until_s)
        if keep.any():
            self._t_s.append(t_s[keep])
            self._rate_dps.append(np.full(int(keep.sum()), rate_dps))
            self._codes.append(codes[keep])

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self._t_s:
            return np.empty(0), np.empty(0), np.empty((0, len(CHANNELS)), dtype=np.int32)
        t_s = np.concatenate(self._t_s)
        keep = t_s < self.keep_until_s  # samples taken before the end was known
        return (t_s[keep], np.concatenate(self._rate_dps)[keep],
                np.concatenate(self._codes)[keep])


class Capture:
    """One run of one profile on one unit; `run()` blocks until the run ends."""

    def __init__(self, turntable: TurntableController, base_station: BaseStationReader,
                 request: CaptureRequest, run_dir: Path, sample_rate_hz: float = 200.0,
                 on_status: Callable[[dict], None] | None = None,
                 on_step: Callable[[CapturedStep], None] | None = None,
                 status_interval_s: float = 0.15, status_timeout_s: float = 2.0) -> None:
        """`status_timeout_s` (wall): a controller silent this long ends the run as an error.

        The caller opens both devices (turntable.open()) and closes them after run().
        """
        self.profile, self.mount = validate_request(request)
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz!r}")
        if not status_timeout_s > 0:
            raise ValueError(f"status_timeout_s must be > 0 seconds, got {status_timeout_s!r}")
        self.turntable = turntable
        self.base_station = base_station
        self.request = request
        self.run_dir = Path(run_dir)
        self.sample_rate_hz = float(sample_rate_hz)
        self.on_status = on_status
        self.on_step = on_step
        self.status_interval_s = status_interval_s
        self.status_timeout_s = status_timeout_s
        self.run_id = request.run_id or uuid.uuid4().hex
        self.planned_steps = self.profile.steps(request.radius_m)
        self._continuous = self.profile.stimulus == "azimuth"
        self._abort_reason: str | None = None
        self._abort_lock = threading.Lock()
        self._aborted = threading.Event()

    def abort(self, reason: str = "operator abort") -> None:
        """End the run as "aborted" with `reason`; safe from any thread or a signal handler."""
        with self._abort_lock:
            if self._abort_reason is None:
                self._abort_reason = reason
        self._aborted.set()

    # -- the run ---------------------------------------------------------------------------

    def run(self) -> CaptureResult:
        self._started_wall_s = time.monotonic()
        self._discard_stale_samples()
        counts = self.base_station.counts
        self._counts_at_start = PacketCounts(counts.accepted, dict(counts.rejected))
        self._clock = _DeviceClock(self.sample_rate_hz)
        self._status: TableStatus | None = None
        self._open: _StepWindow | None = None
        self._closing: list[_StepWindow] = []
        self._steps_written = 0
        self._unit_id: int | None = None
        self._last_report_wall_s = -math.inf
        self._writer = RunDirWriter(self.run_dir, self._header())
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        pumps = [_Pump("base station", self.base_station.read_samples, self._events),
                 _Pump("turntable", self.turntable.read_status, self._events)]
        outcome, reason = "error", "capture failed"
        try:
            self._start_program()
            for pump in pumps:
                pump.start()
            outcome, reason = self._follow_program()
            self._finish_closing_steps()
        except _RunEnded as ended:
            outcome, reason = ended.outcome, ended.reason
        finally:
            # Teardown always runs. The pumps first: the driver has one caller at a time.
            for pump in pumps:
                pump.request_stop()
            for pump in pumps:
                if pump.is_alive():
                    pump.join()
            self.turntable.stop()
            self._write_ready_steps(every=True)
            counts = self._run_counts()
            self._writer.update(outcome=outcome, reason=reason, finished_at=_utc_now(),
                                unit_id=self._unit_id, first_sequence=self._clock.first_sequence,
                                packets={"accepted": counts.accepted, "rejected": counts.rejected})
            self._report(final={"outcome": outcome, "reason": reason})
        return CaptureResult(outcome, reason, self._steps_written, self.run_dir, counts)

    def _discard_stale_samples(self) -> None:
        started_s = time.monotonic()
        try:
            while time.monotonic() - started_s < _STALE_DRAIN_MAX_S:
                live = len(self.base_station.read_samples(0.0)) <= _LIVE_SAMPLES_PER_READ
                if live and time.monotonic() - started_s >= _STALE_DRAIN_MIN_S:
                    return
        except DeviceError:
            pass  # the sample pump meets it again and ends the run with its reason

    def _header(self) -> dict:
        stimulus = self.profile.stimulus
        # The azimuth validation integrates the gyro on the up axis, like a rate test.
        axis, sign = self.mount.aligned("centripetal" if stimulus == "centripetal" else "rate")
        return {
            "device_serial": self.request.device_serial,
            "device_model": self.request.device_model,
            "stimulus": stimulus,
            "radius_m": self.request.radius_m if stimulus == "centripetal" else None,
            "centripetal_sign": sign if stimulus == "centripetal" else None,
            "sample_rate_hz": self.sample_rate_hz,
            "channels": [{"name": n, "kind": k, "unit": u} for n, k, u in CHANNELS],
            "orientation": str(self.mount),
            "aligned_axis": axis,
            "aligned_sign": sign,
            "profile": self.profile.name,
            "program": self.profile.program,
            "steps_total": len(self.planned_steps),
            "settle_s": self.request.settle_s,
            "station": self.request.station,
            "operator": self.request.operator,
            "run_id": self.run_id,
            "started_at": _utc_now(),
            "finished_at": None,
            "outcome": None,
            "reason": None,
            "software_version": _software_version(),
        }

    def _start_program(self) -> None:
        try:
            if self.profile.needs_radius:
                # The MicroLYNX sets a user variable with `NAME = value`; the controller
                # interface has no call for it yet.
                self.turntable.command(f"{RADIUS_VARIABLE} = {self.request.radius_m:.6g}")
            self.turntable.start_program(self.profile.program)
        except DeviceUnplugged as exc:
            raise _RunEnded("error", f"turntable unplugged: {exc}") from exc
        except DeviceError as exc:
            raise _RunEnded("error", f"turntable controller: {exc}") from exc

    def _follow_program(self) -> tuple[str, str | None]:
        last_status_wall_s = time.monotonic()
        while True:
            if self._aborted.is_set():
                raise _RunEnded("aborted", self._abort_reason)
            try:
                source, wall_s, item = self._events.get(timeout=_POLL_S)
            except queue.Empty:
                source = None
            if source == "turntable":
                last_status_wall_s = wall_s
                if self._on_event(source, wall_s, item):
                    return "completed", None
            elif source is not None:
                self._on_event(source, wall_s, item)
            if time.monotonic() - last_status_wall_s > self.status_timeout_s:
                raise _RunEnded("error", self._silence_reason())
            self._write_ready_steps()
            self._report()

    def _on_event(self, source: str, wall_s: float, item) -> bool:
        """One pump event; True when it is the status that ends the program."""
        if isinstance(item, DeviceUnplugged):
            raise _RunEnded("error", f"{source} unplugged: {item}")
        if isinstance(item, DeviceError):
            raise _RunEnded("error", f"{source}: {item}")
        if source == "turntable":
            return self._on_table_status(item, self._clock.now_s(wall_s))
        self._on_samples(wall_s, item)
        return False

    def _silence_reason(self) -> str:
        # The MicroLYNX driver counts the lines it could not read; many of them mean line
        # noise (baud rate, cable), none mean the controller is off or hung.
        malformed = getattr(self.turntable, "malformed_lines", 0)
        if malformed:
            return (f"turntable controller garbled: no readable status line for "
                    f"{self.status_timeout_s:g} s ({malformed} unreadable lines; check the "
                    f"cable and the baud rate)")
        return (f"turntable controller silent: no status line for {self.status_timeout_s:g} s "
                f"(expected one per status period while a program runs)")

    def _on_samples(self, wall_s: float, samples: list[WimuSample]) -> None:
        if self._unit_id is None:
            self._unit_id = samples[0].unit_id
        t_s = self._clock.seconds(np.array([s.sequence for s in samples]), wall_s)
        codes = np.stack([s.codes for s in samples]).astype(np.int32)
        rate_dps = self._status.rate_dps if self._status else 0.0
        for step in (*self._closing, *([self._open] if self._open else [])):
            step.take(t_s, rate_dps, codes)

    def _on_table_status(self, status: TableStatus, device_now_s: float) -> bool:
        """Apply one status line, seen at WIMU time device_now_s; True when the program is done."""
        self._status = status
        if status.estop or status.state is TestState.ESTOP:
            raise _RunEnded("aborted", "e-stop pressed")
        if status.state is TestState.ABORT:
            raise _RunEnded("aborted", "the turntable controller stopped the program before "
                                       "it finished")
        if status.state is TestState.DONE:
            if self._open is not None:
                self._end_step(self._open.last_running_s)
            return True
        if status.state is TestState.RUN:
            step = self._open
            if step is not None and step.index != status.step_index:
                # Its step-end line was lost: end it at the last status that saw it running.
                self._end_step(step.last_running_s)
                step = None
            if step is None:
                step = self._open = self._new_step(status, device_now_s)
            step.commanded_rate_dps = status.commanded_rate_dps
            step.last_running_s = device_now_s
            if step.keep_from_s is None and not status.accelerating:
                step.keep_from_s = device_now_s + self.request.settle_s
        elif status.state is TestState.STEP_END and self._open is not None:
            self._end_step(device_now_s)
        return False

    def _new_step(self, status: TableStatus, device_now_s: float) -> _StepWindow:
        # Azimuth: the first segment starts with the run (later ones open at the step-end
        # before them); a rate step opens once its ramp is over.
        keep_from_s = -math.inf if self._continuous else None
        return _StepWindow(status.step_index, status.commanded_rate_dps, keep_from_s)

    def _end_step(self, device_end_s: float) -> None:
        step, self._open = self._open, None
        trailing_guard_s = 0.0 if self._continuous else self.request.settle_s
        step.keep_until_s = device_end_s - trailing_guard_s
        self._closing.append(step)
        if self._continuous and step.index + 1 < len(self.planned_steps):
            # Segments tile WIMU time: the next one takes every sample from here on, even
            # those that arrive before the controller's status line for it.
            self._open = _StepWindow(step.index + 1, 0.0, step.keep_until_s)

    def _finish_closing_steps(self) -> None:
        """After DONE: let the samples of the last step arrive, then write it."""
        deadline_s = time.monotonic() + _FINAL_SAMPLES_WAIT_S
        while self._closing and time.monotonic() < deadline_s:
            try:
                source, wall_s, item = self._events.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            if source != "turntable":
                self._on_event(source, wall_s, item)
            self._write_ready_steps()

    def _write_ready_steps(self, every: bool = False) -> None:
        """Write each ended step whose samples have all arrived (or all of them: `every`)."""
        while self._closing and (every or self._clock.latest_s >= self._closing[0].keep_until_s):
            self._write_step(self._closing.pop(0))

    def _write_step(self, step: _StepWindow) -> None:
        t_s, rate_dps, codes = step.arrays()
        extra: dict = {"samples": len(t_s)}
        if self._continuous and 0 <= step.index < len(self.planned_steps):
            extra["stop_angle_deg"] = self.planned_steps[step.index].stop_angle_deg
        path = self._writer.write_step(step.index, step.commanded_rate_dps, t_s, rate_dps,
                                       codes, **extra)
        self._steps_written += 1
        if self.on_step is not None:
            self.on_step(CapturedStep(step.index, step.commanded_rate_dps, t_s, rate_dps, codes,
                                      path))

    # -- reporting -------------------------------------------------------------------------

    def _run_counts(self) -> PacketCounts:
        now, start = self.base_station.counts, self._counts_at_start
        rejected = {reason: count - start.rejected.get(reason, 0)
                    for reason, count in now.rejected.items()
                    if count - start.rejected.get(reason, 0)}
        return PacketCounts(now.accepted - start.accepted, rejected)

    def _report(self, final: dict | None = None) -> None:
        if self.on_status is None:
            return
        now_wall_s = time.monotonic()
        if final is None and now_wall_s - self._last_report_wall_s < self.status_interval_s:
            return
        self._last_report_wall_s = now_wall_s
        status = self._status
        counts = self._run_counts()
        message = {
            "table_rate_dps": status.rate_dps if status else 0.0,
            "accelerating": status.accelerating if status else False,
            "step_index": status.step_index if status else None,
            "steps_total": len(self.planned_steps),
            "steps_written": self._steps_written,
            "estop": status.estop if status else False,
            "state": status.state.value if status else TestState.IDLE.value,
            "packets_accepted": counts.accepted,
            "packets_rejected": counts.rejected,
            "elapsed_s": now_wall_s - self._started_wall_s,
        }
        if final is not None:
            message.update(final=True, **final)
        self.on_status(message)
