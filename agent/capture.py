"""The step capture: the paper's Data Gathering tool as a state machine.

Starts the controller's stored program, follows its status lines and files the WIMU's samples
into one step file per step (app.contracts.rundir). Every step is a window of WIMU time: it opens
`settle_s` after the controller says the ramp is over and closes `settle_s` before the
controller's step-end. Time is the WIMU's own (sequence number / sample rate, unwrapped),
never wall time: the simulator's time scale makes wall time meaningless, and the WIMU's clock
is the one the samples were taken by.

The controller's events are placed in WIMU time by the times the controller itself reports,
mapped through the promptly arrived status lines (agent.capture_timing), not by when their lines
arrived: on a busy host a step-end can arrive a good fraction of a second late, and the next
ramp starts at the step-end, not at its arrival. Samples are kept in a record and each
window is cut from it by WIMU time once its end is known and its samples have arrived.

The azimuth validation records every sample, no settle filter, one step per move-and-pause
segment, so the integral of the rate through all segments is the angle travelled. Its
segments are cut in the middle of each pause, where the table is at rest whatever the
timing, and they tile the record: no sample is lost or counted twice.

Samples of another unit id than the first one seen (a second WIMU in range of the base
station) are not part of the run: they are counted as rejected, "other_unit". A base
station that sends none of the unit's samples for `sample_timeout_s` ends the run.

Whatever ends the run, the table is commanded to stop (a stop that fails is in the run's
reason and its header's `stop_failed`) and every closed step stays on disk. Before EXEC the
program and the library on the controller are compared with the repository's
(agent.program_sync); a run never starts one that differs. The capture opens and closes no
port: its caller owns the devices.

Rooms: the request and result types are agent.capture_request, the steps and their windows
agent.capture_steps, time agent.capture_timing; what one run() builds up is one _RunState.
This module is the run's life cycle and event loop (about 340 lines: kept together so the
order of teardown, which matters, reads in one place).
"""
from __future__ import annotations

import math
import queue
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from agent.capture_request import (
    CapturedStep,
    CaptureRequest,
    CaptureResult,
    run_header,
    validate_request,
)
from agent.capture_steps import RunEnded, StepTracker, Window
from agent.capture_timing import DeviceClock, ProgramClock, SampleRecord
from agent.devices.interfaces import (
    BaseStationReader,
    DeviceError,
    DeviceUnplugged,
    PacketCounts,
    TableStatus,
    TestState,
    TurntableController,
    WimuSample,
)
from agent.program_sync import check_program
from agent.programs import StoredProgram
from app.contracts.profiles import RADIUS_VARIABLE, check_radius
from app.contracts.rundir import RunDirWriter

# How long the capture waits for an event: bounds how late abort() and silence are seen.
_POLL_S = 0.05
# How long one device read waits: bounds how long stopping a pump takes at the run's end.
_PUMP_POLL_S = 0.01
# After the program's DONE, how long (wall) the last step may wait for its samples to arrive.
_FINAL_SAMPLES_WAIT_S = 1.0
OTHER_UNIT = "other_unit"
__all__ = ["Capture", "CaptureRequest", "CaptureResult", "CapturedStep", "validate_request"]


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


@dataclass
class _RunState:
    """What one call of Capture.run() builds up, from the first sample to the last step."""

    writer: RunDirWriter
    counts_at_start: PacketCounts
    clock: DeviceClock
    steps: StepTracker
    started_wall_s: float = field(default_factory=time.monotonic)
    record: SampleRecord = field(default_factory=SampleRecord)
    events: queue.SimpleQueue = field(default_factory=queue.SimpleQueue)
    program: StoredProgram | None = None
    steps_written: int = 0
    unit_id: int | None = None
    other_unit_samples: int = 0
    last_report_wall_s: float = -math.inf
    last_samples_wall_s: float = 0.0

    @property
    def program_clock(self) -> ProgramClock:
        return self.steps.program_clock


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


class Capture:
    """One run of one profile on one unit; `run()` blocks until the run ends."""

    def __init__(self, turntable: TurntableController, base_station: BaseStationReader,
                 request: CaptureRequest, run_dir: Path, sample_rate_hz: float = 200.0,
                 on_status: Callable[[dict], None] | None = None,
                 on_step: Callable[[CapturedStep], None] | None = None,
                 status_interval_s: float = 0.15, status_timeout_s: float = 1.5,
                 sample_timeout_s: float = 2.0) -> None:
        """`status_timeout_s` (wall): a controller silent this long ends the run as an error;
        `sample_timeout_s` (wall): so does a base station that sends none of the unit's
        samples this long.

        The caller opens both devices (turntable.open()) and closes them after run().
        """
        self.profile, self.mount = validate_request(request)
        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz!r}")
        for name, value in (("status_timeout_s", status_timeout_s),
                            ("sample_timeout_s", sample_timeout_s)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0 seconds, got {value!r}")
        self.turntable = turntable
        self.base_station = base_station
        self.request = request
        self.run_dir = Path(run_dir)
        self.sample_rate_hz = float(sample_rate_hz)
        self.on_status = on_status
        self.on_step = on_step
        self.status_interval_s = status_interval_s
        self.status_timeout_s = status_timeout_s
        self.sample_timeout_s = sample_timeout_s
        self.run_id = request.run_id or uuid.uuid4().hex
        self.planned_steps = self.profile.steps(request.radius_m)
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
        started_wall_s = time.monotonic()
        self._discard_stale_samples()
        counts = self.base_station.counts
        clock = DeviceClock(self.sample_rate_hz)
        self._run = run = _RunState(
            writer=RunDirWriter(self.run_dir, self._header()),
            counts_at_start=PacketCounts(counts.accepted, dict(counts.rejected)),
            clock=clock,
            steps=StepTracker(self.profile.stimulus == "azimuth", self.request.settle_s,
                              ProgramClock(clock)),
            started_wall_s=started_wall_s)
        pumps = [_Pump("base station", self.base_station.read_samples, run.events),
                 _Pump("turntable", self.turntable.read_status, run.events)]
        outcome: str = "error"
        reason: str | None = "capture failed"
        try:
            self._start_program()
            for pump in pumps:
                pump.start()
            outcome, reason = self._follow_program()
            self._finish_closing_steps()
        except RunEnded as ended:
            outcome, reason = ended.outcome, ended.reason
        finally:
            # Teardown always runs. The pumps first: the driver has one caller at a time.
            for pump in pumps:
                pump.request_stop()
            for pump in pumps:
                if pump.is_alive():
                    pump.join()
            stop_failed = self.turntable.stop()
            if stop_failed is not None:
                reason = stop_failed if reason is None else f"{reason}; {stop_failed}"
            self._write_ready_steps(every=True)
            counts = self._run_counts()
            run.writer.update(outcome=outcome, reason=reason, finished_at=_utc_now(),
                              stop_failed=stop_failed, unit_id=run.unit_id,
                              first_sequence=run.clock.first_sequence,
                              packets={"accepted": counts.accepted, "rejected": counts.rejected})
            self._report(final={"outcome": outcome, "reason": reason,
                                "stop_failed": stop_failed})
        return CaptureResult(outcome, reason, self._run.steps_written, self.run_dir, counts)

    def _discard_stale_samples(self) -> None:
        # What the port buffered while nobody read was sampled before the run.
        try:
            self.base_station.discard_input()
        except DeviceError:
            pass  # the sample pump meets it again and ends the run with its reason

    def _header(self) -> dict:
        return run_header(self.request, self.profile, self.mount, self.sample_rate_hz,
                          run_id=self.run_id, steps_total=len(self.planned_steps),
                          started_at=_utc_now())

    def _start_program(self) -> None:
        try:
            # Never start a program that is not the one this software was written for.
            self._run.program = check_program(self.turntable, self.profile.program)
            if self.profile.needs_radius:
                self.turntable.set_variable(RADIUS_VARIABLE,
                                            check_radius(self.profile.name, self.request.radius_m))
            self.turntable.start_program(self.profile.program)
        except DeviceUnplugged as exc:
            raise RunEnded("error", f"turntable unplugged: {exc}") from exc
        except DeviceError as exc:
            raise RunEnded("error", f"turntable controller: {exc}") from exc

    def _check_version(self) -> None:
        """The program's PV line, once it has come, names the version checked before EXEC."""
        printed = getattr(self.turntable, "program_version", None)
        program = self._run.program
        if printed is None or program is None:
            return
        expected = (program.label, program.version)
        if printed != expected:
            raise RunEnded("error", f"turntable controller runs program {printed[0]} version "
                                    f"{printed[1]}, expected {expected[0]} {expected[1]}")

    def _follow_program(self) -> tuple[str, str | None]:
        last_status_wall_s = self._run.last_samples_wall_s = time.monotonic()
        while True:
            if self._aborted.is_set():
                raise RunEnded("aborted", self._abort_reason or "operator abort")
            try:
                source, wall_s, item = self._run.events.get(timeout=_POLL_S)
            except queue.Empty:
                source = None
            if source == "turntable":
                last_status_wall_s = wall_s
                if self._on_event(source, wall_s, item):
                    return "completed", None
            elif source is not None:
                self._on_event(source, wall_s, item)
            now_wall_s = time.monotonic()
            if now_wall_s - last_status_wall_s > self.status_timeout_s:
                raise RunEnded("error", self._silence_reason())
            if now_wall_s - self._run.last_samples_wall_s > self.sample_timeout_s:
                raise RunEnded("error", self._no_samples_reason())
            self._write_ready_steps()
            self._report()

    def _on_event(self, source: str, wall_s: float, item) -> bool:
        """One pump event; True when it is the status that ends the program."""
        if isinstance(item, DeviceUnplugged):
            raise RunEnded("error", f"{source} unplugged: {item}")
        if isinstance(item, DeviceError):
            raise RunEnded("error", f"{source}: {item}")
        if source == "turntable":
            return self._on_table_status(
                item, self._run.program_clock.date(item.program_time_s, wall_s))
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

    def _no_samples_reason(self) -> str:
        whose = "" if self._run.unit_id is None else f" of unit {self._run.unit_id}"
        return (f"base station sent no samples{whose} for {self.sample_timeout_s:g} s "
                f"(expected {self.sample_rate_hz:g} per second; check that the WIMU is on "
                f"and in range)")

    def _on_samples(self, wall_s: float, samples: list[WimuSample]) -> None:
        if self._run.unit_id is None:
            self._run.unit_id = samples[0].unit_id
        ours = [s for s in samples if s.unit_id == self._run.unit_id]
        self._run.other_unit_samples += len(samples) - len(ours)
        if not ours:
            return
        t_s, kept = self._run.clock.seconds(np.array([s.sequence for s in ours]), wall_s)
        if kept.any():
            self._run.last_samples_wall_s = wall_s
            codes = np.stack([s.codes for s, keep in zip(ours, kept, strict=True) if keep])
            self._run.record.add_samples(t_s, codes.astype(np.int32))

    def _on_table_status(self, status: TableStatus, program_s: float) -> bool:
        """Apply one status line, of program time program_s; True when the program is done."""
        self._check_version()
        self._run.record.add_status(program_s, status.rate_dps)
        return self._run.steps.on_status(status, program_s)

    def _finish_closing_steps(self) -> None:
        """After DONE: let the samples of the last step arrive, then write it."""
        deadline_s = time.monotonic() + _FINAL_SAMPLES_WAIT_S
        while self._run.steps.closing and time.monotonic() < deadline_s:
            try:
                source, wall_s, item = self._run.events.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            if source != "turntable":
                self._on_event(source, wall_s, item)
            self._write_ready_steps()

    def _write_ready_steps(self, every: bool = False) -> None:
        """Write each ended step whose samples have all arrived (or all of them: `every`)."""
        steps = self._run.steps
        while steps.closing and (every or steps.ready(self._run.clock.latest_s)):
            self._write_step(steps.closing.pop(0))

    def _write_step(self, window: Window) -> None:
        steps = self._run.steps
        from_s, until_s = steps.bounds(window)
        if steps.continuous:
            steps.segment_from_s = until_s  # segments tile WIMU time as they are cut
        t_s, rate_dps, codes = self._run.record.cut(from_s, until_s, self._run.program_clock)
        extra: dict = {"samples": len(t_s)}
        if steps.continuous and 0 <= window.index < len(self.planned_steps):
            extra["stop_angle_deg"] = self.planned_steps[window.index].stop_angle_deg
        path = self._run.writer.write_step(window.index, window.commanded_rate_dps, t_s,
                                           rate_dps, codes, **extra)
        self._run.steps_written += 1
        if self.on_step is not None:
            self.on_step(CapturedStep(window.index, window.commanded_rate_dps, t_s, rate_dps,
                                      codes, path))

    # -- reporting -------------------------------------------------------------------------

    def _run_counts(self) -> PacketCounts:
        """This run's packets: the reader's counts since the start, less the other units'."""
        now, start = self.base_station.counts, self._run.counts_at_start
        rejected = {reason: count - start.rejected.get(reason, 0)
                    for reason, count in now.rejected.items()
                    if count - start.rejected.get(reason, 0)}
        if self._run.other_unit_samples:
            rejected[OTHER_UNIT] = self._run.other_unit_samples
        # Packets the WIMU clock refused (duplicate, reordered, replayed) are not data either.
        rejected.update(self._run.clock.dropped)
        dropped = sum(self._run.clock.dropped.values())
        return PacketCounts(now.accepted - start.accepted - self._run.other_unit_samples - dropped,
                            rejected)

    def _report(self, final: dict | None = None) -> None:
        if self.on_status is None:
            return
        now_wall_s = time.monotonic()
        if final is None and now_wall_s - self._run.last_report_wall_s < self.status_interval_s:
            return
        self._run.last_report_wall_s = now_wall_s
        status = self._run.steps.status
        counts = self._run_counts()
        message = {
            "table_rate_dps": status.rate_dps if status else 0.0,
            "accelerating": status.accelerating if status else False,
            "step_index": status.step_index if status else None,
            "steps_total": len(self.planned_steps),
            "steps_written": self._run.steps_written,
            "estop": status.estop if status else False,
            "state": status.state.value if status else TestState.IDLE.value,
            "packets_accepted": counts.accepted,
            "packets_rejected": counts.rejected,
            "elapsed_s": now_wall_s - self._run.started_wall_s,
        }
        if final is not None:
            message.update(final=True, **final)
        self.on_status(message)
