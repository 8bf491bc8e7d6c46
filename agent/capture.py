"""The step capture: the paper's Data Gathering tool as a state machine.

Starts the controller's stored program, follows its status lines and files the WIMU's samples
into one step file per step (agent.rundir). A sample is kept only when it is at least
`settle_s` of WIMU time away from any change of the table's motion: after the controller says
the ramp is over, and before its step-end. Time is the WIMU's own (sequence number / sample
rate, unwrapped), never wall time: the simulator's time scale makes wall time meaningless,
and the WIMU's clock is the one the samples were taken by.

The trailing `settle_s` is dropped too because the controller's step-end reaches us late (a
50-character status line takes 50 ms at 9600 baud) and the next ramp starts right after it.

The azimuth validation records every sample, no settle filter, one step per move-and-pause
segment, so the integral of the rate through all segments is the angle travelled.

Whatever ends the run, the table is commanded to stop and every closed step stays on disk.
The capture opens and closes no port: its caller owns the devices.
"""
from __future__ import annotations

import importlib.metadata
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
from agent.profiles import Profile, get_profile
from agent.rundir import RunDirWriter

OUTCOMES = ("completed", "aborted", "error")
_SEQUENCE_MODULO = 65536
# How long one wait for a status line lasts: bounds how late abort() and silence are seen.
_POLL_S = 0.05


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
    table_rate_dps: np.ndarray  # the rate the controller reported when the sample arrived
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
    """Internal: the run is over for `reason` (outcome "aborted" or "error")."""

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
    if not request.settle_s >= 0:
        raise ValueError(f"settle_s must be >= 0 seconds, got {request.settle_s!r}")
    if profile.needs_radius:
        profile.steps(request.radius_m)  # raises with the expected form
    return profile, mount


class _DeviceClock:
    """WIMU time in seconds from its 16-bit packet counter, unwrapped."""

    def __init__(self, sample_rate_hz: float) -> None:
        self.sample_rate_hz = sample_rate_hz
        self.first_sequence: int | None = None
        self._last_raw = 0
        self._unwrapped = 0

    def seconds(self, sequences: np.ndarray) -> np.ndarray:
        """Seconds since the first sample ever seen, for consecutive batches of sequences."""
        if self.first_sequence is None:
            self.first_sequence = self._last_raw = int(sequences[0])
        steps = np.diff(np.concatenate(([self._last_raw], sequences))) % _SEQUENCE_MODULO
        unwrapped = self._unwrapped + np.cumsum(steps)
        self._last_raw, self._unwrapped = int(sequences[-1]), int(unwrapped[-1])
        return unwrapped / self.sample_rate_hz


class _SamplePump(threading.Thread):
    """Reads the base station on its own thread so neither stream waits for the other."""

    def __init__(self, base_station: BaseStationReader) -> None:
        super().__init__(name="capture-samples", daemon=True)
        self.base_station = base_station
        self.batches: queue.SimpleQueue[list[WimuSample] | DeviceError] = queue.SimpleQueue()
        self._stopping = threading.Event()

    def run(self) -> None:
        while not self._stopping.is_set():
            try:
                samples = self.base_station.read_samples(_POLL_S)
            except DeviceError as exc:
                self.batches.put(exc)
                return
            if samples:
                self.batches.put(samples)

    def stop(self) -> None:
        self._stopping.set()
        self.join()


class _OpenStep:
    """Samples of the step the controller is in, before its step-end closes it."""

    def __init__(self, index: int, commanded_rate_dps: float) -> None:
        self.index = index
        self.commanded_rate_dps = commanded_rate_dps
        self.keep_from_s: float | None = None   # WIMU time from which samples count
        self.t_s: list[np.ndarray] = []
        self.rate_dps: list[np.ndarray] = []
        self.codes: list[np.ndarray] = []

    def add(self, t_s: np.ndarray, rate_dps: float, codes: np.ndarray) -> None:
        self.t_s.append(t_s)
        self.rate_dps.append(np.full(len(t_s), rate_dps))
        self.codes.append(codes)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.t_s:
            return np.empty(0), np.empty(0), np.empty((0, len(CHANNELS)), dtype=np.int32)
        return np.concatenate(self.t_s), np.concatenate(self.rate_dps), np.concatenate(self.codes)


class Capture:
    """One run of one profile on one unit; `run()` blocks until the run ends."""

    def __init__(self, turntable: TurntableController, base_station: BaseStationReader,
                 request: CaptureRequest, run_dir: Path, sample_rate_hz: float = 200.0,
                 on_status: Callable[[dict], None] | None = None,
                 on_step: Callable[[CapturedStep], None] | None = None,
                 status_interval_s: float = 0.15, status_timeout_s: float = 2.0) -> None:
        """`status_timeout_s` (wall): a controller silent this long ends the run as an error."""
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
        self.steps_total = len(self.profile.steps(request.radius_m))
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
        self._counts_at_start = PacketCounts(self.base_station.counts.accepted,
                                             dict(self.base_station.counts.rejected))
        self._clock = _DeviceClock(self.sample_rate_hz)
        self._latest_t_s = 0.0
        self._status: TableStatus | None = None
        self._open: _OpenStep | None = None
        self._pending_segment: _OpenStep | None = None
        self._steps_written = 0
        self._unit_id: int | None = None
        self._last_report_wall_s = float("-inf")
        self._writer = RunDirWriter(self.run_dir, self._header())
        pump = _SamplePump(self.base_station)
        outcome, reason = "error", "capture failed"
        try:
            pump.start()
            outcome, reason = self._follow_program(pump)
        except _RunEnded as ended:
            outcome, reason = ended.outcome, ended.reason
        finally:
            # Teardown always runs: the table first (safety), then the sample thread.
            self.turntable.stop()
            pump.stop()
            counts = self._run_counts()
            self._writer.update(outcome=outcome, reason=reason, finished_at=_utc_now(),
                                unit_id=self._unit_id, first_sequence=self._clock.first_sequence,
                                packets={"accepted": counts.accepted, "rejected": counts.rejected})
            self._report(final={"outcome": outcome, "reason": reason})
        return CaptureResult(outcome, reason, self._steps_written, self.run_dir, counts)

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
            "steps_total": self.steps_total,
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

    def _follow_program(self, pump: _SamplePump) -> tuple[str, str | None]:
        try:
            if self.profile.needs_radius:
                self.turntable.set_radius(self.request.radius_m)
            self.turntable.start_program(self.profile.program)
        except DeviceError as exc:
            raise _RunEnded("error", f"turntable controller: {exc}") from exc
        last_status_wall_s = time.monotonic()
        while True:
            if self._aborted.is_set():
                raise _RunEnded("aborted", self._abort_reason)
            try:
                status = self.turntable.read_status(_POLL_S)
            except DeviceUnplugged as exc:
                raise _RunEnded("error", f"turntable controller unplugged: {exc}") from exc
            except DeviceError as exc:
                raise _RunEnded("error", f"turntable controller: {exc}") from exc
            # Samples that arrived before this status belong to the state before it.
            self._drain(pump)
            now_wall_s = time.monotonic()
            if status is None:
                if now_wall_s - last_status_wall_s > self.status_timeout_s:
                    raise _RunEnded("error", f"turntable controller silent: no status line for "
                                             f"{self.status_timeout_s:g} s")
            else:
                last_status_wall_s = now_wall_s
                if self._on_table_status(status):
                    return "completed", None
            self._report()

    def _drain(self, pump: _SamplePump) -> None:
        while True:
            try:
                batch = pump.batches.get_nowait()
            except queue.Empty:
                return
            if isinstance(batch, DeviceUnplugged):
                raise _RunEnded("error", f"base station unplugged: {batch}")
            if isinstance(batch, DeviceError):
                raise _RunEnded("error", f"base station: {batch}")
            self._on_samples(batch)

    def _on_samples(self, batch: list[WimuSample]) -> None:
        if self._unit_id is None:
            self._unit_id = batch[0].unit_id
        t_s = self._clock.seconds(np.array([s.sequence for s in batch]))
        self._latest_t_s = float(t_s[-1])
        codes = np.stack([s.codes for s in batch]).astype(np.int32)
        rate_dps = self._status.rate_dps if self._status else 0.0
        if self.profile.stimulus == "azimuth":
            # Every sample counts; those between segments open the next one.
            target = self._open or self._pending()
            target.add(t_s, rate_dps, codes)
            return
        step = self._open
        if step is None or step.keep_from_s is None:
            return
        keep = t_s >= step.keep_from_s
        if keep.any():
            step.add(t_s[keep], rate_dps, codes[keep])

    def _pending(self) -> _OpenStep:
        if self._pending_segment is None:
            self._pending_segment = _OpenStep(-1, 0.0)
        return self._pending_segment

    def _on_table_status(self, status: TableStatus) -> bool:
        """Apply one status line; True when the program has finished."""
        self._status = status
        if status.estop or status.state is TestState.ESTOP:
            raise _RunEnded("aborted", "e-stop pressed")
        if status.state is TestState.ABORT:
            raise _RunEnded("aborted", "the turntable controller stopped the program before it "
                                       "finished")
        if status.state is TestState.DONE:
            return True
        if status.state is TestState.RUN:
            if self._open is not None and self._open.index != status.step_index:
                self._close_step()  # its step-end was lost; the new step ends it all the same
            if self._open is None:
                self._open_step(status)
            if not status.accelerating and self._open.keep_from_s is None:
                self._open.keep_from_s = self._latest_t_s + self.request.settle_s
        elif status.state is TestState.STEP_END and self._open is not None:
            self._close_step()
        return False

    def _open_step(self, status: TableStatus) -> None:
        step = _OpenStep(status.step_index, status.commanded_rate_dps)
        if self._pending_segment is not None:
            step.t_s, step.rate_dps, step.codes = (self._pending_segment.t_s,
                                                   self._pending_segment.rate_dps,
                                                   self._pending_segment.codes)
            self._pending_segment = None
        self._open = step

    def _close_step(self) -> None:
        step, self._open = self._open, None
        t_s, rate_dps, codes = step.arrays()
        extra = {}
        if self.profile.stimulus == "azimuth":
            planned = self.profile.steps()
            if 0 <= step.index < len(planned):
                extra["stop_angle_deg"] = planned[step.index].stop_angle_deg
        else:
            keep = t_s <= self._latest_t_s - self.request.settle_s
            t_s, rate_dps, codes = t_s[keep], rate_dps[keep], codes[keep]
        extra["samples"] = len(t_s)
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
            "steps_total": self.steps_total,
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
