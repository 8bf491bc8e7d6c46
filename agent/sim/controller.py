"""The simulated MicroLYNX's state and commands: variables, motion, program memory, programs.

`execute(line)` runs one typed line and returns its reply lines, or raises MxError with the
controller's code. `poll(now_s)` runs the stored program that EXEC started (agent.sim.mxlang)
and returns when it next needs to run. What a program prints goes to `emit`, and only what
a program prints: the controller has no status output of its own.

Units: user units are MUNIT microsteps; the motor has MICROSTEPS_PER_REV, so the default MUNIT
makes every position, rate and acceleration on the wire degrees, deg/s and deg/s^2.
`VEL` is the profile velocity (the pulse rate the controller commands); the table's physical
rate, ringing and ripple included, is what the WIMU senses, and no controller variable reads it.
"""
from __future__ import annotations

from collections.abc import Callable

from agent.sim.clock import SimClock
from agent.sim.motion import TableMotion
from agent.sim.mxlang.errors import (
    ERROR_ESTOP_ACTIVE,
    ERROR_ILLEGAL_VARIABLE,
    ERROR_PROGRAM_NOT_FOUND,
    ERROR_PROGRAM_RUNNING,
    ERROR_STALL,
    ERROR_UNACCEPTABLE_COMMAND,
    ERROR_VALUE_OUT_OF_RANGE,
    MxError,
)
from agent.sim.mxlang.executor import Executor, Value, evaluate, render
from agent.sim.mxlang.memory import ProgramEntry, ProgramMemory
from agent.sim.mxlang.parse import parse_line

FIRMWARE_VERSION = "1.552"
# Assumption: a 200 step/rev motor (HR-4700) at MSEL = 256 microsteps per step.
MICROSTEPS_PER_REV = 200 * 256
DEFAULT_MUNIT = MICROSTEPS_PER_REV / 360.0  # user units = degrees
ESTOP_INPUT = "IO21"  # (sim) the input the e-stop switch is wired to: 1 while pressed
_SYSTEM_VARIABLES = frozenset({
    "POS", "VEL", "MVG", "ERR", "ERROR", "ACCL", "DECL", "VI", "VM", "MUNIT", "ECHO",
    ESTOP_INPUT, "VER", "SER"})


class Controller:
    def __init__(self, motion: TableMotion, clock: SimClock, emit: Callable[[str], None], *,
                 serial_number: str) -> None:
        self.motion = motion
        self.clock = clock
        self.serial_number = serial_number
        self._emit = emit
        self.user_variables: dict[str, float] = {}
        self.memory = ProgramMemory()
        self.entry: ProgramEntry | None = None
        self.program: Executor | None = None
        self.estop_pressed = False
        self.error = 0
        self.echo_mode = 0
        self._munit = DEFAULT_MUNIT
        self._vi = 0.0
        self._vm = 360.0 / self._deg_per_unit
        self._pos_offset_deg = 0.0

    # -- what the thread and the fault switches call ---------------------------------------

    def poll(self, now_s: float) -> float:
        program = self.program
        if program is None or program.finished:
            return float("inf")
        wake_s = program.run_until(now_s)
        if program.error_code is not None:
            self.error = program.error_code
        return wake_s

    def escape(self) -> None:
        """ESC: leave program mode, stop the table at DECL, end the running program."""
        self.entry = None
        self.motion.stop()
        if self.program is not None:
            self.program.stop()

    def stall(self) -> None:
        self.motion.estop()
        self.error = ERROR_STALL

    def press_estop(self, pressed: bool) -> None:
        if pressed:
            self.motion.estop()
        self.estop_pressed = pressed

    @property
    def running(self) -> bool:
        return self.program is not None and not self.program.finished

    # -- typed lines ------------------------------------------------------------------------

    def execute(self, line: str) -> list[str]:
        if self.entry is not None:
            if line.strip().upper() == "PGM":
                self.entry = None  # leave program mode
                return []
            statement = parse_line(line)
            if statement is not None:
                self.entry.add(statement)
            return []
        statement = parse_line(line)
        if statement is None:
            return []
        now_s = self.clock.now_s()
        keyword = statement.keyword
        if keyword == "PRINT":
            return [render(statement.items, lambda name: self.read(name, now_s))]
        if keyword == "VAR":
            assert statement.name is not None and statement.expr is not None
            if statement.name in _SYSTEM_VARIABLES:
                raise MxError(ERROR_ILLEGAL_VARIABLE, f"{statement.name} is a controller variable")
            self.user_variables[statement.name] = self._value(statement.expr, now_s)
        elif keyword == "SET":
            assert statement.name is not None and statement.expr is not None
            self.assign(statement.name, self._value(statement.expr, now_s), now_s)
        elif keyword in ("INC", "DEC"):
            assert statement.name is not None
            step = 1.0 if keyword == "INC" else -1.0
            self.assign(statement.name, self._value(("var", statement.name), now_s) + step,
                        now_s)
        elif keyword in ("SLEW", "SSTP", "MOVA", "MOVR"):
            value = 0.0 if statement.expr is None else self._value(statement.expr, now_s)
            self.motion_command(keyword, value, statement.flag, now_s)
        elif keyword in ("EXEC", "RUN"):
            assert statement.name is not None
            self._exec(statement.name, now_s)
        elif keyword == "PGM":
            if self.running:
                raise MxError(ERROR_PROGRAM_RUNNING, "PGM while a program runs")
            self.entry = self.memory.entry(self.known_variable)
        elif keyword == "LIST":
            return self.memory.listing(statement.name)
        elif keyword != "SAVE":  # SAVE: the simulator keeps everything for its lifetime
            raise MxError(ERROR_UNACCEPTABLE_COMMAND, f"{keyword} runs only in a program")
        return []

    def _value(self, expr: tuple, now_s: float) -> float:
        return evaluate(expr, lambda name: self.read(name, now_s))

    def _exec(self, label: str, now_s: float) -> None:
        if self.estop_pressed:
            raise MxError(ERROR_ESTOP_ACTIVE, "e-stop input pressed")
        if self.running:
            raise MxError(ERROR_PROGRAM_RUNNING, "a program runs")
        if not self.memory.has(label):
            raise MxError(ERROR_PROGRAM_NOT_FOUND, f"no label {label}")
        self.program = Executor(self.memory, self, label, now_s)

    # -- the machine a program runs on (agent.sim.mxlang.executor.Machine) -----------------

    def known_variable(self, name: str) -> bool:
        return name in self.user_variables or name in _SYSTEM_VARIABLES

    def read(self, name: str, t_s: float) -> Value | str:
        if name in self.user_variables:
            return self.user_variables[name]
        dpu = self._deg_per_unit
        readers: dict[str, Callable[[], Value | str]] = {
            "POS": lambda: (self.motion.state_at(t_s).angle_deg + self._pos_offset_deg) / dpu,
            "VEL": lambda: self.motion.profile_rate_dps(t_s) / dpu,
            "MVG": lambda: self.motion.moving(t_s),
            "ERR": lambda: self.error != 0,
            "ERROR": lambda: float(self.error),
            "ACCL": lambda: self.motion.accel_dps2 / dpu,
            "DECL": lambda: self.motion.decel_dps2 / dpu,
            "VI": lambda: self._vi,
            "VM": lambda: self._vm,
            "MUNIT": lambda: self._munit,
            "ECHO": lambda: float(self.echo_mode),
            ESTOP_INPUT: lambda: 1.0 if self.estop_pressed else 0.0,
            "VER": lambda: FIRMWARE_VERSION,
            "SER": lambda: self.serial_number,
        }
        if name not in readers:
            raise MxError(ERROR_ILLEGAL_VARIABLE, f"no variable {name}")
        return readers[name]()

    def assign(self, name: str, value: float, t_s: float) -> None:
        if name in self.user_variables:
            self.user_variables[name] = value
            return
        positive = {"ACCL", "DECL", "VM", "MUNIT"}
        if name in positive and value <= 0 or name == "VI" and value < 0:
            raise MxError(ERROR_VALUE_OUT_OF_RANGE, f"{name} = {value}")
        if name == "ACCL":
            self.motion.accel_dps2 = value * self._deg_per_unit
        elif name == "DECL":
            self.motion.decel_dps2 = value * self._deg_per_unit
        elif name == "VI":
            self._vi = value  # stored only: the simulated stepper starts from any rate
        elif name == "VM":
            self._vm = value
        elif name == "MUNIT":
            # The physical limits stay put; their value in the new units changes.
            self._vm *= self._munit / value
            self._munit = value
        elif name == "POS":
            self._pos_offset_deg = (value * self._deg_per_unit
                                    - self.motion.state_at(t_s).angle_deg)
        elif name == "ECHO":
            if value not in (0, 1, 2):
                raise MxError(ERROR_VALUE_OUT_OF_RANGE, f"ECHO = {value}")
            self.echo_mode = int(value)
        elif name == "ERROR":
            if value != 0:
                raise MxError(ERROR_VALUE_OUT_OF_RANGE, "ERROR can only be cleared")
            self.error = 0
        else:
            raise MxError(ERROR_ILLEGAL_VARIABLE, f"{name} cannot be set")

    def motion_command(self, keyword: str, value: float, flag: int, t_s: float) -> None:
        dpu = self._deg_per_unit
        if keyword == "SSTP":
            self.motion.stop(at_s=t_s)
            if flag == 1 and self.program is not None:
                self.program.stop()
            return
        if self.estop_pressed:
            raise MxError(ERROR_ESTOP_ACTIVE, "e-stop input pressed")
        if keyword == "SLEW":
            self.motion.command_rate(value * dpu, ramp=flag != 1, at_s=t_s)
            return
        if keyword == "MOVA":
            angle_deg = value * dpu - self._pos_offset_deg
        else:
            angle_deg = self.motion.state_at(t_s).angle_deg + value * dpu
        self.motion.command_position(angle_deg, self._vm * dpu, at_s=t_s)

    def motion_done_s(self) -> float:
        return self.motion.arrival_s()

    def print_line(self, text: str) -> None:
        self._emit(text)

    @property
    def _deg_per_unit(self) -> float:
        return self._munit * 360.0 / MICROSTEPS_PER_REV
