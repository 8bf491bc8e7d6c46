"""The controller's test programs: step tables in the MicroLYNX dialect, and their runner.

The stored programs run the profiles' step tables (app.contracts.profiles).

A program is `LBL name`, optionally `VM = rate` (the speed of MOVA moves), then one step per
motion line followed by its dwell: `SLEW rate` or `MOVA angle`, then `DELAY ms`, closed by
`END`. That is the text `LIST` prints and `PGM`/`END` entry accepts. The runner executes each
step the way the lab's stored programs do on the real NSC-1S: command the motion, wait until
it has arrived, wait SETTLE seconds for the transient to die down, then dwell for the DELAY,
printing status lines (docs/turntable-status.md) on every change and every status period.

Values are in the controller's user units (MUNIT); the stored programs assume the default
MUNIT, which makes them degrees and deg/s.
"""
from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from agent.devices.interfaces import TestState
from agent.sim.clock import SimClock
from agent.sim.motion import TableMotion
from app.contracts.profiles import PROFILES, PROGRAM_MOVE_RATE_DPS, PROGRAM_VARIABLES, Profile

NAME_PATTERN = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,7}")  # labels: up to 8 characters


class ProgramError(ValueError):
    """A program line or variable is not what the dialect expects; the message says why."""


@dataclass(frozen=True)
class Step:
    command: str     # "SLEW": value is a rate (units/s); "MOVA": value is a position (units)
    value: float
    dwell_s: float   # the DELAY after arrival and settling


@dataclass(frozen=True)
class Program:
    name: str
    steps: tuple[Step, ...]
    move_rate: float | None = None  # VM for MOVA steps; None keeps the controller's VM

    def listing(self) -> list[str]:
        lines = [f"LBL {self.name}"]
        if self.move_rate is not None:
            lines.append(f"  VM = {self.move_rate:g}")
        for step in self.steps:
            lines.append(f"  {step.command} {step.value:g}")
            lines.append(f"  DELAY {round(step.dwell_s * 1000)}")
        lines.append("END")
        return lines


ProgramSource = Callable[[Mapping[str, float]], Program]


def _stored_program(profile: Profile) -> ProgramSource:
    """The program the lab stores for a profile: its step table as SLEW or MOVA + DELAY."""
    def source(variables: Mapping[str, float]) -> Program:
        try:
            table = profile.table(variables)
        except ValueError as exc:
            raise ProgramError(str(exc)) from None
        steps = tuple(Step("SLEW", s.commanded_rate_dps, s.dwell_s) if s.stop_angle_deg is None
                      else Step("MOVA", s.stop_angle_deg, s.dwell_s) for s in table)
        moves = any(step.command == "MOVA" for step in steps)
        return Program(profile.program, steps, PROGRAM_MOVE_RATE_DPS if moves else None)
    source.__doc__ = profile.table.__doc__
    return source


STORED_PROGRAMS: dict[str, ProgramSource] = {
    profile.program: _stored_program(profile) for profile in PROFILES.values()}
STORED_VARIABLES: dict[str, float] = dict(PROGRAM_VARIABLES)


def _number(text: str, line: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ProgramError(f"expected a number in {line!r}, got {text!r}") from None
    if not math.isfinite(value):
        raise ProgramError(f"expected a finite number in {line!r}, got {text!r}")
    return value


class ProgramBuilder:
    """Collects program lines typed in PGM mode; `add` returns the Program at END."""

    def __init__(self) -> None:
        self._name: str | None = None
        self._steps: list[Step] = []
        self._move_rate: float | None = None

    def add(self, line: str) -> Program | None:
        text = line.split("'", 1)[0].strip()
        if not text:
            return None
        keyword, _, rest = text.partition(" ")
        keyword, rest = keyword.upper(), rest.strip()
        if keyword.startswith("VM") and "=" in text:
            self._move_rate = _number(text.split("=", 1)[1].strip(), line)
        elif keyword == "LBL":
            if self._name is not None or not NAME_PATTERN.fullmatch(rest):
                raise ProgramError(f"expected one 'LBL name' (1-8 letters/digits), got {line!r}")
            self._name = rest
        elif self._name is None:
            raise ProgramError(f"a program starts with 'LBL name', got {line!r}")
        elif keyword in ("SLEW", "MOVA"):
            self._steps.append(Step(keyword, _number(rest, line), 0.0))
        elif keyword == "DELAY":
            delay_ms = _number(rest, line)
            if not self._steps or delay_ms < 0:
                raise ProgramError(f"DELAY needs a preceding SLEW/MOVA and ms >= 0: {line!r}")
            last = self._steps[-1]
            self._steps[-1] = Step(last.command, last.value, last.dwell_s + delay_ms / 1000.0)
        elif keyword == "END":
            if not self._steps:
                raise ProgramError(f"program {self._name} has no SLEW or MOVA step")
            return Program(self._name, tuple(self._steps), self._move_rate)
        else:
            raise ProgramError(
                f"expected LBL, VM =, SLEW, MOVA, DELAY or END in a test program, got {line!r}"
            )
        return None


def format_status(
    rate: float, accelerating: bool, step: int, estop: bool, state: TestState,
    commanded_rate: float, position: float, program_time_s: float,
) -> str:
    """One status line: `ST rate accel step estop state cmd_rate pos time`
    (docs/turntable-status.md)."""
    def number(value: float) -> str:
        return f"{round(value, 3) + 0.0:.3f}"  # + 0.0 turns a rounded -0.0 into 0.0

    return (
        f"ST {number(rate)} {int(accelerating)} {step} {int(estop)} {state.value} "
        f"{number(commanded_rate)} {number(position)} {number(program_time_s)}"
    )


class ProgramRunner:
    """Runs one Program on the table; the controller polls it and it emits status lines."""

    def __init__(
        self,
        program: Program,
        motion: TableMotion,
        clock: SimClock,
        *,
        deg_per_unit: float,
        pos_offset_deg: float,
        move_rate: float,
        settle_s: float,
        status_period_s: float,
        emit: Callable[[str], None],
    ) -> None:
        self.program = program
        self._motion = motion
        self._clock = clock
        self._deg_per_unit = deg_per_unit
        self._pos_offset_deg = pos_offset_deg
        self._move_rate = program.move_rate if program.move_rate is not None else move_rate
        self._settle_s = settle_s
        self._status_period_s = status_period_s
        self._emit_line = emit
        self.finished = False
        self._step = -1
        self._commanded = 0.0
        self._step_end_s = 0.0
        self._stopping = False
        self._accel_reported = False
        self._next_status_s = 0.0
        self._started_s = clock.now_s()  # the program clock's zero: EXEC

    def poll(self, now_s: float) -> float:
        """Advance to now_s, printing what happened; return when it next needs a poll."""
        while not self.finished:
            # A command issued in the previous pass started after the caller's now_s.
            now_s = max(now_s, self._clock.now_s())
            if self._stopping:
                if now_s < self._motion.arrival_s():
                    return self._motion.arrival_s()
                self._emit(now_s, TestState.DONE)
                self.finished = True
            elif self._step < 0 or now_s >= self._step_end_s:
                if self._step >= 0:
                    self._emit(now_s, TestState.STEP_END)
                if self._step + 1 < len(self.program.steps):
                    self._begin_step(self._step + 1, now_s)
                else:
                    self._finish(now_s)
            else:
                if (
                    self._motion.is_accelerating(now_s) != self._accel_reported
                    or now_s >= self._next_status_s
                ):
                    self._emit(now_s, TestState.RUN)
                arrival_s = self._motion.arrival_s()
                wake_s = min(self._next_status_s, self._step_end_s)
                return min(wake_s, arrival_s) if now_s < arrival_s else wake_s
        return math.inf

    def abort(self, now_s: float) -> None:
        """ESC or SSTP 1: the controller has stopped the table; report ABORT and end."""
        self._end(now_s, TestState.ABORT)

    def estop(self, now_s: float) -> None:
        """The e-stop input was pressed: the table is braking; report ESTOP and end."""
        self._end(now_s, TestState.ESTOP)

    def _end(self, now_s: float, state: TestState) -> None:
        if not self.finished:
            self._emit(now_s, state)
            self.finished = True

    def _begin_step(self, index: int, now_s: float) -> None:
        step = self.program.steps[index]
        self._step = index
        if step.command == "SLEW":
            self._commanded = step.value
            self._motion.command_rate(step.value * self._deg_per_unit)
        else:
            # A position step holds the table still at the stop for its dwell.
            self._commanded = 0.0
            self._motion.command_position(
                step.value * self._deg_per_unit - self._pos_offset_deg,
                self._move_rate * self._deg_per_unit,
            )
        self._step_end_s = self._motion.arrival_s() + self._settle_s + step.dwell_s
        self._emit(now_s, TestState.RUN)

    def _finish(self, now_s: float) -> None:
        if self._commanded != 0.0:
            self._motion.stop()
            self._commanded = 0.0
        self._stopping = True

    def _emit(self, now_s: float, state: TestState) -> None:
        # The line reports the table as it is when printed, after any command just issued.
        now_s = max(now_s, self._clock.now_s())
        motion_state = self._motion.state_at(now_s)
        self._accel_reported = self._motion.is_accelerating(now_s)
        self._next_status_s = now_s + self._status_period_s
        self._emit_line(
            format_status(
                rate=motion_state.rate_dps / self._deg_per_unit,
                accelerating=self._accel_reported,
                step=max(self._step, 0),
                estop=state is TestState.ESTOP,
                state=state,
                commanded_rate=self._commanded,
                position=(motion_state.angle_deg + self._pos_offset_deg) / self._deg_per_unit,
                program_time_s=now_s - self._started_s,
            )
        )
