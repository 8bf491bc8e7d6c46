"""The two small interfaces the capture talks to, and the values that cross them.

A second turntable dialect (ACUTROL, Ideal Aerosmith) or base station is one new class that
satisfies one of these protocols; the capture never learns which one it has.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


class TestState(enum.Enum):
    """What the controller's test program says it is doing (see docs/turntable-status.md)."""

    IDLE = "IDLE"          # no program running
    RUN = "RUN"            # inside a step: ramping or dwelling at the step's rate
    STEP_END = "STEPEND"   # the dwell of `step` is over; the next status starts a new step
    DONE = "DONE"          # the program finished every step and stopped the table
    ESTOP = "ESTOP"        # the emergency-stop input is pressed; the table is stopped
    ABORT = "ABORT"        # the program was stopped (ESC, SSTP 1) before it finished


@dataclass(frozen=True)
class TableStatus:
    """One status line of the controller's test program."""

    rate_dps: float        # table rate the controller reports
    accelerating: bool     # True while the controller is ramping toward a new rate
    step_index: int        # index of the current step, from 0
    estop: bool            # emergency-stop input pressed
    state: TestState
    commanded_rate_dps: float  # the rate this step commands
    # The controller's own clock when it printed the line (seconds since the program
    # started), or None from a controller that does not report it. Lines reach us late by
    # however long the serial line and the host took; this time does not.
    program_time_s: float | None = None


class TurntableController(Protocol):
    """A rate-table controller that runs stored test programs and reports their status."""

    def open(self) -> str:
        """Wake the controller, make its echo/prompt mode known; return its firmware banner."""

    def start_program(self, name: str) -> None:
        """Start a stored test program by name (raises DeviceError if unknown)."""

    def read_status(self, timeout_s: float) -> TableStatus | None:
        """Next status line of the running program, or None if none came within timeout_s."""

    def set_variable(self, name: str, value: float) -> None:
        """Set a controller variable a stored program reads (e.g. the mounting radius)."""

    def listing(self, label: str) -> list[str]:
        """The stored program block `label` as the controller lists it (DeviceError if none)."""

    def stop(self) -> str | None:
        """Stop motion and any running program now (ESC, then SSTP 1). Never raises: returns
        None when the controller took the stop, else why the table may still be turning."""

    def close(self) -> None:
        """Release the port. Never raises."""


@dataclass(frozen=True)
class WimuSample:
    """One decoded IMU packet that passed the CRC and the range check."""

    unit_id: int
    sequence: int          # the WIMU's packet counter (wraps at 65536)
    codes: np.ndarray      # int32 raw codes, one per app.contracts.channels.CHANNELS entry


@dataclass
class PacketCounts:
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)  # reason -> count

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


class BaseStationReader(Protocol):
    """The WIMU base station's serial stream, decoded and range-checked."""

    counts: PacketCounts

    def read_samples(self, timeout_s: float) -> list[WimuSample]:
        """Every sample decoded from what arrived within timeout_s (possibly none)."""

    def discard_input(self) -> None:
        """Drop whatever the port buffered before now (a backlog nobody read)."""

    def close(self) -> None:
        """Release the port. Never raises."""


class DeviceError(Exception):
    """A device answered wrongly or stopped answering; the message says what was expected."""


class BadProgramLabel(DeviceError, ValueError):
    """A program label the dialect cannot name (MicroLYNX: 1-8 letters/digits, a letter
    first); raised before anything is sent, by every call that takes a label."""


class DeviceUnplugged(DeviceError):
    """The port went away (EIO, no data on a ready fd, the file vanished)."""
