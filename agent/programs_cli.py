"""`wimucal programs`: check (and with --upload, first enter) the controller's stored programs.

    wimucal programs --turntable /dev/serial/by-id/usb-FTDI_...-port0 [--upload]

Prints one line per program: `ok <label> <version>` or `DIFFERS <label>: why`. Exit status
0 when every program on the controller is the repository's, 1 when one differs or is
missing, 2 when the controller cannot be reached. It is a command of its own, not under
`wimucal station` (the server's station accounts): it runs on the lab PC with the agent's
install and touches only the serial port.
"""
from __future__ import annotations

import argparse
import sys

from agent.devices.interfaces import DeviceError
from agent.devices.microlynx import MicroLynx
from agent.program_sync import check_programs, upload_programs
from agent.programs import stored_program


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--turntable", required=True,
                        help="turntable controller port: a device path or pyserial URL")
    parser.add_argument("--upload", action="store_true",
                        help="declare the variables and enter every program block first "
                             "(then SAVE), replacing blocks of the same names")


def run(args: argparse.Namespace) -> int:
    driver = MicroLynx(args.turntable)
    try:
        print(driver.open())
        if args.upload:
            labels = upload_programs(driver)
            print(f"uploaded {', '.join(labels)}")
        results = check_programs(driver)
    except DeviceError as exc:
        print(f"wimucal programs: {exc}", file=sys.stderr)
        return 2
    finally:
        driver.close()
    for label, problem in results.items():
        if problem is None:
            print(f"ok {label} {stored_program(label).version}")
        else:
            print(f"DIFFERS {label}: {problem}")
    return 0 if all(problem is None for problem in results.values()) else 1
