"""The steps of a run as the controller's status lines describe them, and their windows.

`StepTracker.on_status` applies one status line (dated in program time): it opens a step at
its first RUN line, notes when the ramp ended (its first line not accelerating) or, for the
azimuth validation, when the table came to rest, and closes it at its STEPEND (or, when
that line was lost, at the last line that saw it running). A closed step becomes a window in
program time; `bounds` maps it onto WIMU time with the capture's settle margin. E-stop and
ABORT lines end the run (RunEnded).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from agent.capture_timing import ProgramClock
from agent.devices.interfaces import TableStatus, TestState


class RunEnded(Exception):
    """The run is over, as `outcome` ("aborted" or "error"), for `reason`."""

    def __init__(self, outcome: str, reason: str) -> None:
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason


@dataclass
class _Step:
    """One step as the controller's status lines describe it, in program time."""

    index: int
    commanded_rate_dps: float
    last_running_s: float                 # its latest RUN line
    settled_s: float | None = None        # its first line not accelerating (rate steps)
    # Azimuth: its first line at rest since the table last moved. Printed after the table
    # arrived, however late the controller got round to it, so the pause lies after it.
    rested_s: float | None = None


@dataclass
class Window:
    """An ended step's window in program time; mapped onto WIMU time when it is cut, by
    then with the best mapping the status lines have given. `from_s` None: the segment
    starts where the one before it was cut (azimuth)."""

    index: int
    commanded_rate_dps: float
    from_s: float | None
    until_s: float


@dataclass
class StepTracker:
    continuous: bool          # azimuth: segments tile the record, cut mid-pause
    settle_s: float           # WIMU seconds left out after the ramp and before the step-end
    program_clock: ProgramClock
    status: TableStatus | None = None
    closing: list[Window] = field(default_factory=list)
    # Azimuth segments tile WIMU time: each one starts where the one before it was cut.
    segment_from_s: float = -math.inf
    _open: _Step | None = None

    def on_status(self, status: TableStatus, program_s: float) -> bool:
        """Apply one status line, of program time program_s; True when the program is done."""
        self.status = status
        if status.estop or status.state is TestState.ESTOP:
            raise RunEnded("aborted", "e-stop pressed")
        if status.state is TestState.ABORT:
            raise RunEnded("aborted", "the turntable controller stopped the program before "
                                      "it finished")
        if status.state is TestState.DONE:
            if self._open is not None:
                self._end_step(self._open.last_running_s)
            return True
        if status.state is TestState.RUN:
            self._running(status, program_s)
        elif status.state is TestState.STEP_END and self._open is not None:
            self._end_step(program_s)
        return False

    def _running(self, status: TableStatus, program_s: float) -> None:
        step = self._open
        if step is not None and step.index != status.step_index:
            # Its step-end line was lost: end it at the last status that saw it running.
            self._end_step(step.last_running_s)
            step = None
        if step is None:
            step = self._open = _Step(status.step_index, status.commanded_rate_dps, program_s)
        step.commanded_rate_dps = status.commanded_rate_dps
        step.last_running_s = program_s
        if status.accelerating or status.rate_dps != 0.0:
            step.rested_s = None
        elif step.rested_s is None:
            step.rested_s = program_s
        if step.settled_s is None and not status.accelerating:
            step.settled_s = program_s

    def _end_step(self, ended_s: float) -> None:
        """Close the open step, which ended at program time ended_s."""
        step, self._open = self._open, None
        if step is None:
            return
        if self.continuous:
            # Mid-pause: the table is at rest there, whichever way the timing errs.
            rested_s = ended_s if step.rested_s is None else step.rested_s
            from_s, until_s = None, (rested_s + ended_s) / 2.0
        else:
            from_s, until_s = step.settled_s, ended_s
            if from_s is None:
                from_s = until_s = ended_s  # it never stopped accelerating: no samples
        self.closing.append(Window(step.index, step.commanded_rate_dps, from_s, until_s))

    def bounds(self, window: Window) -> tuple[float, float]:
        """The window in WIMU time: from_s <= t < until_s."""
        device_s = self.program_clock.device_s
        if window.from_s is None:
            return self.segment_from_s, device_s(window.until_s)
        return (device_s(window.from_s) + self.settle_s,
                device_s(window.until_s) - self.settle_s)

    def ready(self, latest_s: float) -> bool:
        """The first closed window's samples have all arrived (the WIMU is past its end)."""
        return bool(self.closing) and self.program_clock.ready and (
            latest_s >= self.bounds(self.closing[0])[1])
