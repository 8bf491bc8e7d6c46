"""The simulated Newmark NSC-1S (an IMS MicroLYNX) on a pty, speaking the MicroLYNX dialect.

Full duplex by default (ECHO = 0): every received character is echoed, a line ends with CR
(an LF after CR is ignored), replies follow on their own lines and then the prompt `>`, or
`?` when the command failed; the error code persists (PRINT ERROR) until `ERROR = 0`. ESC
aborts motion and programs and is answered `#` and a prompt. The commands, variables and
programs are agent.sim.controller's; this module is the port: bytes, echo, prompts, and the
thread that runs the stored program between them. docs/turntable-status.md describes the
dialect and the status lines the test programs print; docs/simulator.md the interpreter.

One thread owns the port: it handles input, runs the program and writes its output.
The e-stop input and the fault switches may be used from any thread.
"""
from __future__ import annotations

import random
import re
import threading

from agent.programs import VARIABLES_FILE, read_source, upload_order
from agent.sim.clock import SimClock
from agent.sim.controller import DEFAULT_MUNIT, FIRMWARE_VERSION, MICROSTEPS_PER_REV, Controller
from agent.sim.motion import TableMotion
from agent.sim.mxlang.errors import MxError
from agent.sim.pty import PtyDevice
from app.contracts.profiles import PROGRAM_SETTLE_S

__all__ = ["DEFAULT_MUNIT", "FIRMWARE_VERSION", "MICROSTEPS_PER_REV", "SimTurntable"]

ESC = 0x1B
_MAX_WAIT_WALL_S = 0.02  # the thread re-checks the program and e-stop at least this often
# ...and at most this often: a program's 10 ms ticks are 1 ms of wall time at x10, and waking
# for each would take the interpreter (and the GIL of a test running the agent in-process)
# a thousand times a second. The program keeps its own time (agent.sim.mxlang.executor), so
# running a few ticks at once only delays the lines it prints, by less than this.
_MIN_WAIT_WALL_S = 0.004


class SimTurntable:
    def __init__(
        self,
        pty: PtyDevice,
        motion: TableMotion,
        clock: SimClock,
        *,
        stored_programs: bool = True,
        serial_number: str = "NSC1S-0001",
        settle_s: float = PROGRAM_SETTLE_S,
        garble_seed: int = 0,
    ) -> None:
        """`stored_programs`: the repository's programs (agent/programs) are in memory at
        power-up, as the lab left them after uploading and SAVE; False: memory is empty."""
        self.pty = pty
        self.motion = motion
        self.clock = clock
        self.serial_number = serial_number
        # Fault switches: fraction of output lines corrupted (0..1); silent = answers nothing;
        # mute = answers commands but what programs PRINT goes nowhere (a controller whose
        # programs were written without status lines, or print to another port).
        self.garble = 0.0
        self.silent = False
        self.mute = False
        self._rng = random.Random(garble_seed)
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._line = bytearray()
        self._last_byte = 0
        self._out: list[str] = []
        self._deferred: list[str] = []
        self.controller = Controller(motion, clock, self._emit_program_line,
                                     serial_number=serial_number)
        if stored_programs:
            self._load_stored_programs()
            self.controller.execute(f"SETTLE = {settle_s!r}")

    def _load_stored_programs(self) -> None:
        for line in read_source(VARIABLES_FILE).splitlines():
            self.controller.execute(line)
        for name in upload_order():
            self.controller.execute("PGM 100")
            for line in read_source(name).splitlines():
                self.controller.execute(line)
            self.controller.execute("PGM")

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
        """The e-stop input: the table brakes now; a running program sees the input (IO21)."""
        with self._lock:
            self.controller.press_estop(True)

    def release_estop(self) -> None:
        with self._lock:
            self.controller.press_estop(False)

    def stall(self) -> None:
        """The encoder saw a stall (error 7001): the table stops; the program sees ERROR."""
        with self._lock:
            self.controller.stall()

    @property
    def estop_pressed(self) -> bool:
        return self.controller.estop_pressed

    def run_program_until(self, t_s: float) -> None:
        """Run the stored program up to t_s, from any thread. The WIMU's thread calls it
        before it samples up to t_s, so each move the program gives by then is in the samples
        at the program's own time however late this port's thread is woken (a real
        controller's timer never waits for the host)."""
        with self._lock:
            self.controller.poll(t_s)
            self._flush()

    # -- the port -------------------------------------------------------------------------

    def _serve(self) -> None:
        while not self._stopping.is_set():
            with self._lock:
                now_s = self.clock.now_s()
                wake_s = self.controller.poll(now_s)
                self._flush()
            wait_wall_s = min(max(self.clock.wall_seconds(wake_s - now_s), _MIN_WAIT_WALL_S),
                              _MAX_WAIT_WALL_S)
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
        if self.mute:
            return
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
            if self.controller.echo_mode == 0:
                self._out.append("\r\n")
            self._execute(line)
        elif byte in (0x08, 0x7F):
            if self._line:
                self._line.pop()
                if self.controller.echo_mode == 0:
                    self._out.append("\b \b")
        elif byte < 0x80:  # line noise above ASCII is dropped, as the UART's parser does
            self._line.append(byte)
            if self.controller.echo_mode == 0:
                self._out.append(chr(byte))

    def _escape(self) -> None:
        self._line.clear()
        self.controller.escape()
        if self.controller.echo_mode != 2:
            self._out.append("#\r\n>")

    def _execute(self, line: str) -> None:
        try:
            reply = self.controller.execute(line) if line else []
            prompt = ">"
        except MxError as exc:
            self.controller.error = exc.code
            reply, prompt = [], "?"
        if reply:
            self._out.append("".join(f"{text}\r\n" for text in reply) + "\r\n")
        if self.controller.echo_mode != 2:  # ECHO = 2 answers only PRINT and LIST
            self._out.append(prompt)
