"""`wimucal capture`: run one test profile on one unit and write its run directory.

Progress goes to stderr: a bar redrawn in place on a terminal, one line per step otherwise.
Exit status: 0 completed, 1 error (device fault), 3 aborted (e-stop, Ctrl-C), 2 bad usage.
Ctrl-C (or SIGTERM) aborts cleanly: the table is stopped and every finished step is kept.
"""
from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from agent.capture import Capture, CapturedStep, CaptureRequest, validate_request
from agent.devices.base_station import TinyOsBaseStation
from agent.devices.interfaces import DeviceError
from agent.devices.microlynx import MicroLynx
from app.contracts.profiles import PROFILES

EXIT_CODES = {"completed": 0, "error": 1, "aborted": 3}
EXIT_USAGE = 2
_BAR_CELLS = 30


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = ("Ports are device paths or pyserial URLs (loop://, socket://host:port, "
                     "spy://...). Exit status: 0 completed, 1 error, 2 bad usage, 3 aborted.")
    parser.add_argument("--turntable", metavar="PORT", required=True,
                        help="the turntable controller's serial port")
    parser.add_argument("--base-station", metavar="PORT", required=True,
                        help="the WIMU base station's serial port")
    parser.add_argument("--profile", metavar="NAME", required=True, choices=sorted(PROFILES),
                        help="test profile: " + ", ".join(PROFILES))
    parser.add_argument("--serial", metavar="SN", required=True,
                        help="the serial number on the unit under test")
    parser.add_argument("--out", metavar="DIR", type=Path, required=True,
                        help="run directory to write (must not already hold a run)")
    parser.add_argument("--orientation", metavar="O", default="+z",
                        help="how the unit is mounted: <up>[,<inward>] (default +z)")
    parser.add_argument("--radius", metavar="M", type=float,
                        help="mounting radius in metres (the acctst profile needs it)")
    parser.add_argument("--operator", metavar="NAME", default="", help="who runs the test")
    parser.add_argument("--station", metavar="NAME", default="", help="which turntable station")
    parser.add_argument("--settle", metavar="S", type=float, default=0.25,
                        help="seconds of WIMU time dropped after each ramp and before each "
                             "step end (default 0.25)")
    parser.add_argument("--sample-rate", metavar="HZ", type=float, default=200.0,
                        help="the WIMU's sample rate (default 200)")
    parser.add_argument("--status-timeout", metavar="S", type=float, default=2.0,
                        help="a controller silent this many seconds ends the run (default 2)")
    parser.add_argument("--sample-timeout", metavar="S", type=float, default=2.0,
                        help="a base station that sends no samples of the unit this many "
                             "seconds ends the run (default 2)")


class _Progress:
    """Draws the run's progress on stderr from the capture's status and step callbacks."""

    def __init__(self, stream=sys.stderr) -> None:
        self.stream = stream
        self.redraw = stream.isatty()

    def on_status(self, status: dict) -> None:
        if status.get("final"):
            if self.redraw:
                self.stream.write("\n")
            return
        if not self.redraw:
            return
        done, total = status["steps_written"], status["steps_total"]
        filled = round(_BAR_CELLS * done / total) if total else 0
        rejected = sum(status["packets_rejected"].values())
        self.stream.write(f"\r[{'#' * filled}{'-' * (_BAR_CELLS - filled)}] step {done}/{total}"
                          f"  {status['table_rate_dps']:9.2f} deg/s  {status['state']:<7}"
                          f"  packets {status['packets_accepted']} (+{rejected} rejected)")
        self.stream.flush()

    def on_step(self, step: CapturedStep) -> None:
        if not self.redraw:
            self.stream.write(f"step {step.index}: {step.commanded_rate_dps:g} deg/s, "
                              f"{len(step.t_s)} samples -> {step.file.name}\n")
            self.stream.flush()


def _fail(message: str) -> int:
    print(f"wimucal capture: {message}", file=sys.stderr)
    return EXIT_USAGE


def run(args: argparse.Namespace) -> int:
    if (args.out / "run.json").exists():
        return _fail(f"--out {args.out}: already holds a run; expected a new directory")
    request = CaptureRequest(profile=args.profile, device_serial=args.serial,
                             orientation=args.orientation, radius_m=args.radius,
                             operator=args.operator, station=args.station, settle_s=args.settle)
    try:
        validate_request(request)
    except ValueError as exc:
        return _fail(str(exc))
    progress = _Progress()
    turntable = base_station = None
    try:
        try:
            turntable = MicroLynx(args.turntable)
            turntable.open()
            base_station = TinyOsBaseStation(args.base_station)
        except DeviceError as exc:
            print(f"wimucal capture: {exc}", file=sys.stderr)
            return EXIT_CODES["error"]
        try:
            capture = Capture(turntable, base_station, request, args.out,
                              sample_rate_hz=args.sample_rate, on_status=progress.on_status,
                              on_step=progress.on_step, status_timeout_s=args.status_timeout,
                              sample_timeout_s=args.sample_timeout)
        except ValueError as exc:
            return _fail(str(exc))
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda *_: capture.abort("interrupted by the operator"))
        result = capture.run()
    finally:
        for device in (base_station, turntable):
            if device is not None:
                device.close()
    summary = f"{result.outcome}: {result.steps} steps in {result.run_dir}"
    print(summary + (f" ({result.reason})" if result.reason else ""), file=sys.stderr)
    return EXIT_CODES[result.outcome]
