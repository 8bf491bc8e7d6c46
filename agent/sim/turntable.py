"""The simulated Newmark NSC-1S (an IMS MicroLYNX) on a pty, speaking the MicroLYNX dialect.

Full duplex by default (ECHO = 0): every received character is echoed, a line ends with CR
(an LF after CR is ignored), replies follow on their own lines and then the prompt `>`, or
`?` when the command failed; the error code persists (PRINT ERROR) until `ERROR = 0`. ESC
aborts motion and programs and is answered `#` and a prompt. See docs/turntable-status.md for
the command set, the error codes and the status lines the test programs print.

Units: user units are MUNIT microsteps; the motor has MICROSTEPS_PER_REV, so the default MUNIT
makes every position, rate and acceleration on the wire degrees, deg/s and deg/s^2.

One thread owns the port: it handles input, polls the running program and writes its output.
The e-stop input and the fault switches may be used from any thread.
"""
from __future__ import annotations

import math
import random
import re
import threading

from agent.sim.clock import SimClock
from agent.sim.motion import TableMotion
from agent.sim.programs import (
    NAME_PATTERN,
    STORED_PROGRAMS,
    STORED_VARIABLES,
    Program,
    ProgramBuilder,
    ProgramError,
    ProgramRunner,
    ProgramSource,
)
from agent.sim.pty import PtyDevice
from app.contracts.profiles import PROGRAM_SETTLE_S

FIRMWARE_VERSION = "1.552"
# Assumption: a 200 step/rev motor (HR-4700) at MSEL = 256 microsteps per step.
MICROSTEPS_PER_REV = 200 * 256
DEFAULT_MUNIT = MICROSTEPS_PER_REV / 360.0  # user units = degrees
ESC = 0x1B

# Error codes, grouped by thousands as on the MicroLYNX. Codes marked (sim) are our choice
# where the manual's number was not found; the driver's ERROR_MEANINGS names them all.
ERROR_UNACCEPTABLE_COMMAND = 4013
ERROR_ILLEGAL_VARIABLE = 5001
ERROR_ESTOP_ACTIVE = 6003         # (sim) motion refused while the e-stop input is pressed
ERROR_STALL = 7001
ERROR_PROGRAM_NOT_FOUND = 8001    # (sim) EXEC of a label that is not in memory
ERROR_PROGRAM_RUNNING = 8002      # (sim) EXEC while a program runs
ERROR_VALUE_OUT_OF_RANGE = 9001   # (sim) e.g. ACCL = 0, ECHO = 3

_ASSIGNMENT = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)\s*=\s*(\S.*)$")
_PRINT_ITEM = re.compile(r'"([^"]*)"|([^,]+)')
_MAX_WAIT_WALL_S = 0.02  # the thread re-checks the program and e-stop at least this often


class _CommandError(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def _flag(value: bool) -> str:
    return "TRUE" if value else "FALSE"


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _CommandError(ERROR_UNACCEPTABLE_COMMAND) from None
    if not math.isfinite(value):
        raise _CommandError(ERROR_VALUE_OUT_OF_RANGE)
    return value


def _entered(program: Program) -> ProgramSource:
    """A program typed in by PGM/END: the same whatever the variables."""
    return lambda variables: program


class SimTurntable:
    def __init__(
        self,
        pty: PtyDevice,
        motion: TableMotion,
        clock: SimClock,
        programs: dict[str, ProgramSource] | None = None,
        *,
        serial_number: str = "NSC1S-0001",
        settle_s: float = PROGRAM_SETTLE_S,
        status_period_s: float = 0.1,
        garble_seed: int = 0,
    ) -> None:
        if not status_period_s > 0:
            raise ValueError(
                f"status_period_s must be > 0 simulated seconds, got {status_period_s!r}")
        self.pty = pty
        self.motion = motion
        self.clock = clock
        self.serial_number = serial_number
        self.status_period_s = status_period_s
        # Fault switches: fraction of output lines corrupted (0..1); silent = answers nothing.
        self.garble = 0.0
        self.silent = False
        self._rng = random.Random(garble_seed)
        self._programs = {name.lower(): source
                          for name, source in (programs or STORED_PROGRAMS).items()}
        self._user_vars: dict[str, float] = {**STORED_VARIABLES, "SETTLE": settle_s}
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._line = bytearray()
        self._last_byte = 0
        self._out: list[str] = []
        self._deferred: list[str] = []
        self._echo_mode = 0
        self._error = 0
        self._munit = DEFAULT_MUNIT
        self._vi = 0.0
        self._vm = 360.0 / self._deg_per_unit
        self._pos_offset_deg = 0.0
        self._estop_pressed = False
        self._runner: ProgramRunner | None = None
        self._builder: ProgramBuilder | None = None

    # -- thread control, e-stop input and faults ------------------------------------------

    def start(self) -> None:
        """Power up: print the banner and serve the port from a thread of our own."""
        self._out.append(f"VER = {FIRMWARE_VERSION} SER = {self.serial_number}\r\n>")
        self._flush()
        self._thread = threading.Thread(target=self._serve, name="sim-turntable", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def unplug(self) -> None:
        """Pull the cable: the pty closes and the agent's next read or write fails."""
        self.pty.unplug()

    def press_estop(self) -> None:
        """The e-stop input: brake the table now; a running program reports ESTOP and ends."""
        with self._lock:
            self._estop_pressed = True
            self.motion.estop()
            if self._runner is not None:
                self._runner.estop(self.clock.now_s())
            self._flush()

    def release_estop(self) -> None:
        with self._lock:
            self._estop_pressed = False

    def stall(self) -> None:
        """The encoder saw a stall (error 7001): the table stops, a running program aborts."""
        with self._lock:
            self.motion.estop()
            self._error = ERROR_STALL
            if self._runner is not None:
                self._runner.abort(self.clock.now_s())
            self._flush()

    @property
    def estop_pressed(self) -> bool:
        return self._estop_pressed

    # -- the port -------------------------------------------------------------------------

    def _serve(self) -> None:
        while not self._stopping.is_set():
            with self._lock:
                now_s = self.clock.now_s()
                wake_s = self._runner.poll(now_s) if self._runner is not None else math.inf
                self._flush()
            wait_wall_s = min(max(self.clock.wall_seconds(wake_s - now_s), 0.0), _MAX_WAIT_WALL_S)
            try:
                data = self.pty.read(timeout_s=wait_wall_s)
            except (EOFError, OSError):
                return  # unplugged
            if not data:
                continue
            with self._lock:
                if not self.silent:
                    for byte in data:
                        self._on_byte(byte)
                self._flush()

    def _flush(self) -> None:
        if not self._line and self._deferred:
            self._out.extend(self._deferred)
            self._deferred.clear()
        text, self._out = "".join(self._out), []
        if not text or self.silent:
            return
        data = text.encode("ascii")
        if self.garble > 0:
            data = self._garbled(data)
        try:
            self.pty.write(data)
        except (EOFError, OSError):
            pass  # unplugged: the serving thread ends at its next read

    def _garbled(self, data: bytes) -> bytes:
        """Line noise: a corrupted line keeps its length and CR LF, with its high bits set."""
        pieces = re.split(rb"(\r\n)", data)
        return b"".join(
            bytes(b | 0x80 for b in piece)
            if piece and piece != b"\r\n" and self._rng.random() < self.garble
            else piece
            for piece in pieces
        )

    def _emit_program_line(self, line: str) -> None:
        # A program's PRINT waits while the operator is half-way through typing a line, so
        # the echo of a command is never split by a status line.
        (self._deferred if self._line else self._out).append(line + "\r\n")

    def _on_byte(self, byte: int) -> None:
        last, self._last_byte = self._last_byte, byte
        if byte == ESC:
            self._escape()
        elif byte == 0x0A and last == 0x0D:
            return  # CR LF: the CR already ended the line
        elif byte in (0x0D, 0x0A):
            line = self._line.decode("ascii", errors="replace").strip()
            self._line.clear()
            if self._echo_mode == 0:
                self._out.append("\r\n")
            self._execute(line)
        elif byte in (0x08, 0x7F):
            if self._line:
                self._line.pop()
                if self._echo_mode == 0:
                    self._out.append("\b \b")
        elif byte < 0x80:  # line noise above ASCII is dropped, as the UART's parser does
            self._line.append(byte)
            if self._echo_mode == 0:
                self._out.append(chr(byte))

    def _escape(self) -> None:
        self._line.clear()
        self._builder = None
        self.motion.stop()
        if self._runner is not None:
            self._runner.abort(self.clock.now_s())
        if self._echo_mode != 2:
            self._out.append("#\r\n>")

    def _execute(self, line: str) -> None:
        try:
            reply = self._dispatch(line) if line else []
            prompt = ">"
        except _CommandError as exc:
            self._error = exc.code
            reply, prompt = [], "?"
        if reply:
            self._out.append("".join(f"{text}\r\n" for text in reply) + "\r\n")
        if self._echo_mode != 2:  # ECHO = 2 answers only PRINT and LIST
            self._out.append(prompt)

    # -- commands -------------------------------------------------------------------------

    def _dispatch(self, line: str) -> list[str]:
        if self._builder is not None:
            return self._program_entry(line)
        keyword, _, rest = line.partition(" ")
        keyword, rest = keyword.upper(), rest.strip()
        if keyword == "PRINT":
            return self._print(rest)
        if keyword == "VAR":
            return self._declare(rest)
        assignment = _ASSIGNMENT.match(line)
        if assignment:
            self._assign(assignment.group(1).upper(), assignment.group(2).strip())
            return []
        commands = {
            "SLEW": self._slew, "SSTP": self._sstp, "MOVA": self._mova, "MOVR": self._movr,
            "EXEC": self._exec, "PGM": self._pgm, "LIST": self._list, "SAVE": self._save,
        }
        if keyword in commands:
            return commands[keyword](rest)
        if not rest and line.lower() in self._programs:
            return self._exec(line)  # typing a label runs its program
        raise _CommandError(ERROR_UNACCEPTABLE_COMMAND)

    def _program_entry(self, line: str) -> list[str]:
        if line.upper() == "PGM":
            self._builder = None  # leave program mode
            return []
        builder = self._builder
        assert builder is not None  # _dispatch sends lines here only in program mode
        try:
            program = builder.add(line)
        except ProgramError:
            raise _CommandError(ERROR_UNACCEPTABLE_COMMAND) from None
        if program is not None:
            self._programs[program.name.lower()] = _entered(program)
            self._builder = ProgramBuilder()
        return []

    def _print(self, rest: str) -> list[str]:
        items = _PRINT_ITEM.findall(rest)
        if not items:
            raise _CommandError(ERROR_UNACCEPTABLE_COMMAND)
        text = "".join(
            quoted if quoted or not name.strip() else self._read(name.strip().upper())
            for quoted, name in items
        )
        return [text]

    def _read(self, name: str) -> str:
        now_s = self.clock.now_s()
        state = self.motion.state_at(now_s)
        if name in self._user_vars:
            return f"{self._user_vars[name]:g}"
        readers = {
            "POS": lambda: f"{(state.angle_deg + self._pos_offset_deg) / self._deg_per_unit:.3f}",
            "VEL": lambda: f"{state.rate_dps / self._deg_per_unit:.3f}",
            "MVG": lambda: _flag(self.motion.moving(now_s)),
            "ERR": lambda: _flag(self._error != 0),
            "ERROR": lambda: str(self._error),
            "ACCL": lambda: f"{self.motion.accel_dps2 / self._deg_per_unit:g}",
            "DECL": lambda: f"{self.motion.decel_dps2 / self._deg_per_unit:g}",
            "VI": lambda: f"{self._vi:g}",
            "VM": lambda: f"{self._vm:g}",
            "MUNIT": lambda: f"{self._munit:g}",
            "ECHO": lambda: str(self._echo_mode),
            "VER": lambda: FIRMWARE_VERSION,
            "SER": lambda: self.serial_number,
        }
        if name not in readers:
            raise _CommandError(ERROR_ILLEGAL_VARIABLE)
        return readers[name]()

    def _assign(self, name: str, text: str) -> None:
        value = _number(text)
        if name in self._user_vars:
            self._user_vars[name] = value
            return
        positive = {"ACCL", "DECL", "VM", "MUNIT"}
        if name in positive and value <= 0 or name == "VI" and value < 0:
            raise _CommandError(ERROR_VALUE_OUT_OF_RANGE)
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
            self._pos_offset_deg = value * self._deg_per_unit - self.motion.state_at(
                self.clock.now_s()
            ).angle_deg
        elif name == "ECHO":
            if value not in (0, 1, 2):
                raise _CommandError(ERROR_VALUE_OUT_OF_RANGE)
            self._echo_mode = int(value)
        elif name == "ERROR":
            if value != 0:
                raise _CommandError(ERROR_VALUE_OUT_OF_RANGE)
            self._error = 0
        else:
            raise _CommandError(ERROR_ILLEGAL_VARIABLE)

    def _declare(self, rest: str) -> list[str]:
        assignment = _ASSIGNMENT.match(rest)
        if not assignment or not NAME_PATTERN.fullmatch(assignment.group(1)):
            raise _CommandError(ERROR_ILLEGAL_VARIABLE)
        self._user_vars[assignment.group(1).upper()] = _number(assignment.group(2).strip())
        return []

    def _refuse_motion_on_estop(self) -> None:
        if self._estop_pressed:
            raise _CommandError(ERROR_ESTOP_ACTIVE)

    def _slew(self, rest: str) -> list[str]:
        rate_text, _, no_ramp = rest.partition(",")
        rate = _number(rate_text.strip())
        if no_ramp.strip() not in ("", "0", "1"):
            raise _CommandError(ERROR_UNACCEPTABLE_COMMAND)
        self._refuse_motion_on_estop()
        self.motion.command_rate(rate * self._deg_per_unit, ramp=no_ramp.strip() != "1")
        return []

    def _sstp(self, rest: str) -> list[str]:
        if rest not in ("", "0", "1"):
            raise _CommandError(ERROR_UNACCEPTABLE_COMMAND)
        self.motion.stop()
        if rest == "1" and self._runner is not None:
            self._runner.abort(self.clock.now_s())
        return []

    def _mova(self, rest: str) -> list[str]:
        self._move_to_deg(_number(rest) * self._deg_per_unit - self._pos_offset_deg)
        return []

    def _movr(self, rest: str) -> list[str]:
        distance_deg = _number(rest) * self._deg_per_unit
        self._move_to_deg(self.motion.state_at(self.clock.now_s()).angle_deg + distance_deg)
        return []

    def _move_to_deg(self, angle_deg: float) -> None:
        self._refuse_motion_on_estop()
        self.motion.command_position(angle_deg, self._vm * self._deg_per_unit)

    def _exec(self, rest: str) -> list[str]:
        self._refuse_motion_on_estop()
        if self._runner is not None and not self._runner.finished:
            raise _CommandError(ERROR_PROGRAM_RUNNING)
        source = self._programs.get(rest.strip().lower())
        if source is None:
            raise _CommandError(ERROR_PROGRAM_NOT_FOUND)
        try:
            program = source(self._user_vars)
        except ProgramError:
            raise _CommandError(ERROR_VALUE_OUT_OF_RANGE) from None
        self._runner = ProgramRunner(
            program,
            self.motion,
            self.clock,
            deg_per_unit=self._deg_per_unit,
            pos_offset_deg=self._pos_offset_deg,
            move_rate=self._vm,
            settle_s=self._user_vars["SETTLE"],
            status_period_s=self.status_period_s,
            emit=self._emit_program_line,
        )
        return []

    def _pgm(self, rest: str) -> list[str]:
        # The address is accepted and ignored: the sim stores programs by label.
        if rest:
            _number(rest)
        self._builder = ProgramBuilder()
        return []

    def _list(self, rest: str) -> list[str]:
        names = [rest.strip().lower()] if rest.strip() else sorted(self._programs)
        if any(name not in self._programs for name in names):
            raise _CommandError(ERROR_PROGRAM_NOT_FOUND)
        lines: list[str] = []
        for name in names:
            lines += self._listing(name)
        return lines

    def _listing(self, name: str) -> list[str]:
        try:
            program: Program = self._programs[name](self._user_vars)
        except ProgramError:
            return [f"' {name}: variables out of range"]
        return program.listing()

    def _save(self, rest: str) -> list[str]:
        return []  # programs and variables live as long as the simulator

    @property
    def _deg_per_unit(self) -> float:
        return self._munit * 360.0 / MICROSTEPS_PER_REV
