"""Driver for the Newmark NSC-1S turntable controller, an IMS MicroLYNX, in its ASCII dialect.

The exchange, as in the MicroLYNX manual: a command line ends with CR; in full duplex
(ECHO = 0) the controller echoes it, prints any reply lines, then the prompt `>`, or `?` when
the command failed. The failure's code is read with `PRINT ERROR` and persists until
`ERROR = 0`. ESC aborts motion and programs and is answered `#` and a prompt. A running test
program prints status lines at any time (docs/turntable-status.md); they are queued for
`read_status` even when they arrive in the middle of a command's reply.

One caller (the capture) uses a driver at a time; it is not thread-safe.
"""
from __future__ import annotations

import logging
import math
import re
import time
from collections import deque

import serial

from agent.devices.interfaces import (
    BadProgramLabel,
    DeviceError,
    DeviceUnplugged,
    TableStatus,
    TestState,
)

log = logging.getLogger(__name__)

BAUD_RATE = 9600
ESC = b"\x1b"
LABEL_PATTERN = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,7}")  # program labels: 1-8 characters
VARIABLE_PATTERN = LABEL_PATTERN  # user variables are named like labels (VAR)
_READ_SLICE_S = 0.05  # a blocking read never hides a deadline by more than this

ERROR_GROUPS = {
    2: "I/O", 3: "clock", 4: "syntax", 5: "variable", 6: "motion", 7: "encoder",
    8: "memory", 9: "range",
}
ERROR_MEANINGS = {
    4013: "unacceptable command",
    5001: "illegal variable",
    6001: "plus limit switch",
    6002: "minus limit switch",
    6003: "motion refused: e-stop input active",
    7001: "stall detected",
    8001: "program label not found",
    8002: "a program is already running",
    8003: "branch to an undefined label",
    8004: "label already defined",
    8005: "RET without CALL, or CALLs nested too deep",
    9001: "value out of range",
}


def check_label(label: str) -> str:
    """The label, if the dialect can name it; BadProgramLabel saying what was expected."""
    if not LABEL_PATTERN.fullmatch(label):
        raise BadProgramLabel(f"expected a program label of 1-8 letters/digits (a letter "
                              f"first), got {label!r}")
    return label


def error_meaning(code: int) -> str:
    """The code's meaning, or at least its group (codes are grouped by thousands)."""
    if code in ERROR_MEANINGS:
        return ERROR_MEANINGS[code]
    return f"{ERROR_GROUPS.get(code // 1000, 'unknown')} error"


def parse_status(line: str) -> tuple[TableStatus, float] | None:
    """`ST rate accel step estop state cmd_rate pos [time]` -> (status, position_deg); None if
    malformed. Programs written before the time field print 8 fields: their time is None."""
    fields = line.split()
    if (len(fields) not in (8, 9) or fields[0] != "ST" or fields[2] not in "01"
            or fields[4] not in "01"):
        return None
    try:
        rate_dps, step, cmd_dps, pos_deg = (
            float(fields[1]), int(fields[3]), float(fields[6]), float(fields[7])
        )
        program_time_s = float(fields[8]) if len(fields) == 9 else None
        state = TestState(fields[5])
    except ValueError:
        return None
    if step < 0 or not all(math.isfinite(v) for v in (rate_dps, cmd_dps, pos_deg)):
        return None
    if program_time_s is not None and not (math.isfinite(program_time_s) and program_time_s >= 0):
        return None
    status = TableStatus(
        rate_dps=rate_dps,
        accelerating=fields[2] == "1",
        step_index=step,
        estop=fields[4] == "1",
        state=state,
        commanded_rate_dps=cmd_dps,
        program_time_s=program_time_s,
    )
    return status, pos_deg


class MicroLynx:
    """TurntableController for the MicroLYNX dialect; `url` is anything serial_for_url opens."""

    def __init__(self, url: str, *, answer_timeout_s: float = 2.0) -> None:
        self.url = url
        self.answer_timeout_s = answer_timeout_s
        self.malformed_lines = 0           # garbled or unexpected lines seen and skipped
        self.position_deg: float | None = None  # table position from the last status returned
        # (label, version) from the last `PV label version` line a program printed
        self.program_version: tuple[str, str] | None = None
        self._port: serial.SerialBase | None = None
        self._rx = bytearray()
        self._statuses: deque[tuple[TableStatus, float]] = deque()

    # -- TurntableController --------------------------------------------------------------

    def open(self) -> str:
        """ESC (abort what a previous session left running), ECHO = 0, then VER and SER."""
        try:
            self._port = serial.serial_for_url(self.url, baudrate=BAUD_RATE, timeout=_READ_SLICE_S)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"cannot open turntable controller port {self.url!r}: {exc}") from exc
        self._escape()
        self.command("ECHO = 0")  # full duplex: echo and prompts, whatever was saved
        self._statuses.clear()
        return f"VER = {self.print_value('VER')} SER = {self.print_value('SER')}"

    def start_program(self, name: str) -> None:
        self.command(f"EXEC {check_label(name)}")

    def read_status(self, timeout_s: float) -> TableStatus | None:
        deadline_s = time.monotonic() + timeout_s
        while not self._statuses:
            token = self._next_token(deadline_s)
            if token is None:
                return None
            if token[0] == "line":
                self._absorb(token[1])
        status, self.position_deg = self._statuses.popleft()
        return status

    def set_variable(self, name: str, value: float) -> None:
        """`NAME = value`: a user variable (VAR) or a setting such as ACCL."""
        if not VARIABLE_PATTERN.fullmatch(name):
            raise DeviceError(f"expected a variable name of 1-8 letters/digits, got {name!r}")
        if not math.isfinite(value):
            raise DeviceError(f"expected a finite value for {name}, got {value!r}")
        self.command(f"{name} = {value:.10g}")

    def stop(self) -> str | None:
        if self._port is None:
            return "the turntable port is not open: the table was not commanded to stop"
        try:
            self._escape()
            self.command("SSTP 1")
        except DeviceError as exc:
            log.warning("turntable stop incomplete: %s", exc)
            return f"the stop command failed, the table may still be turning: {exc}"
        return None

    def __enter__(self) -> MicroLynx:
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception as exc:  # noqa: BLE001 - close() never raises, by contract
                log.warning("closing turntable port %s: %s", self.url, exc)

    # -- the dialect ----------------------------------------------------------------------

    def command(self, line: str, timeout_s: float | None = None) -> list[str]:
        """Send one command line; return its reply lines (echo and blank lines removed).

        Raises DeviceError with the controller's error code when it answers `?`, after
        clearing the code with `ERROR = 0`.
        """
        reply, prompt = self._exchange(line, timeout_s)
        if prompt == "?":
            self._raise_refused(line, timeout_s)
        return reply

    def _raise_refused(self, line: str, timeout_s: float | None = None) -> None:
        code_lines, _ = self._exchange("PRINT ERROR", timeout_s)
        self._exchange("ERROR = 0", timeout_s)
        try:
            code = int(code_lines[0])
            meaning = f"error {code} ({error_meaning(code)})"
        except (IndexError, ValueError):
            meaning = f"an error whose code read back as {code_lines!r}"
        raise DeviceError(f"controller refused {line!r}: {meaning}")

    def print_value(self, name: str) -> str:
        """`PRINT name`: the value line (flags read TRUE/FALSE)."""
        reply = self.command(f"PRINT {name}")
        if len(reply) != 1:
            raise DeviceError(f"expected one value line for 'PRINT {name}', got {reply!r}")
        return reply[0]

    def upload(self, lines: list[str]) -> None:
        """Enter one program block: `PGM 100`, its lines, `PGM`. A refused line raises
        DeviceError with its code, read after leaving program mode (there, `PRINT ERROR`
        would be stored as a program line); program mode is left whatever happened."""
        self.command("PGM 100")
        refused = None
        try:
            for line in lines:
                if self._exchange(line, None)[1] == "?":
                    refused = line
                    break
        finally:
            self._exchange("PGM", None)  # leave program mode
        if refused is not None:
            self._raise_refused(refused)

    def listing(self, label: str) -> list[str]:
        """`LIST label`: the block's lines as the controller stores them."""
        check_label(label)
        # A long program takes seconds at 9600 baud (about 1 s per 1000 characters).
        return self.command(f"LIST {label}", timeout_s=max(self.answer_timeout_s, 30.0))

    # -- framing --------------------------------------------------------------------------

    def _escape(self) -> None:
        """ESC, then wait for its `#` and prompt (none comes in ECHO = 2: that is fine)."""
        self._write(ESC)
        deadline_s = time.monotonic() + min(self.answer_timeout_s, 0.5)
        while (token := self._next_token(deadline_s)) is not None:
            if token[0] == "prompt":
                return
            self._absorb(token[1])

    def _exchange(self, line: str, timeout_s: float | None) -> tuple[list[str], str]:
        timeout_s = self.answer_timeout_s if timeout_s is None else timeout_s
        # Stale prompts left over must not be taken for this command's answer.
        self._rx += self._read(wait=False)
        while (token := self._next_token(0.0)) is not None:
            if token[0] == "line":
                self._absorb(token[1])
        self._write(line.encode("ascii") + b"\r")
        deadline_s = time.monotonic() + timeout_s
        echo = " ".join(line.split()).upper()
        echo_seen = False
        reply: list[str] = []
        while (token := self._next_token(deadline_s)) is not None:
            kind, text = token
            if kind == "prompt":
                return reply, text
            if not text:
                continue
            if text.startswith(("ST ", "PV ")):
                self._absorb(text)
            elif not echo_seen and " ".join(text.split()).upper() == echo:
                echo_seen = True
            elif "\ufffd" in text:
                self.malformed_lines += 1  # line noise inside a reply
            else:
                reply.append(text)
        raise DeviceError(
            f"controller did not answer {line!r} within {timeout_s:.1f} s "
            f"(expected its echo, any reply lines and a '>' or '?' prompt)"
        )

    def _absorb(self, text: str) -> None:
        """A line outside any reply: a status line, ESC's `#`, or something malformed."""
        if text.startswith("ST "):
            self._take_status(text)
        elif text.startswith("PV ") and len(text.split()) == 3:
            label, version = text.split()[1:]
            self.program_version = (label, version)
        elif text not in ("", "#"):
            self.malformed_lines += 1

    def _take_status(self, text: str) -> None:
        """Queue a status line; count it as malformed if it does not parse."""
        parsed = parse_status(text)
        if parsed is None:
            self.malformed_lines += 1
        else:
            self._statuses.append(parsed)

    def _next_token(self, deadline_s: float) -> tuple[str, str] | None:
        """("prompt", ">"|"?") or ("line", text) from the port, or None at the deadline."""
        while True:
            if bytes(self._rx[:1]) in (b">", b"?"):
                prompt = chr(self._rx[0])
                del self._rx[0]
                return "prompt", prompt
            newline = self._rx.find(b"\n")
            if newline >= 0:
                raw = bytes(self._rx[:newline])
                del self._rx[: newline + 1]
                return "line", raw.decode("ascii", errors="replace").strip()
            if time.monotonic() >= deadline_s:
                return None
            self._rx += self._read(wait=True)

    def _read(self, wait: bool) -> bytes:
        """What the port holds; with wait, block up to _READ_SLICE_S for at least a byte."""
        port = self._require_port()
        try:
            waiting = port.in_waiting
            return port.read(waiting or 1) if waiting or wait else b""
        except (serial.SerialException, OSError) as exc:
            raise DeviceUnplugged(f"turntable controller port {self.url} went away: {exc}") from exc

    def _write(self, data: bytes) -> None:
        port = self._require_port()
        try:
            port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise DeviceUnplugged(f"turntable controller port {self.url} went away: {exc}") from exc

    def _require_port(self) -> serial.SerialBase:
        if self._port is None:
            raise DeviceError(f"turntable controller port {self.url} is not open: "
                              "call open() first")
        return self._port
