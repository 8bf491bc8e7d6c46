"""`wimucal simulate`: the simulated turntable and WIMU base station, until interrupted.

Prints one JSON line, {"turntable": PTY, "base_station": PTY, "truth": PATH, "control": SOCKET},
then serves both ptys and the control socket (docs/simulator.md) until SIGINT or SIGTERM.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import threading
from pathlib import Path

from agent.sim.station import SimulatedStation
from agent.sim.wimu import UnitTruth
from app.contracts.orientation import Mount, OrientationError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    unit = parser.add_mutually_exclusive_group()
    unit.add_argument("--unit", metavar="TRUTH.json", type=Path,
                      help="simulate the unit described by this truth file")
    unit.add_argument("--seed", metavar="N", type=int, default=0,
                      help="draw a unit from this seed and write its truth file (default 0)")
    parser.add_argument("--time-scale", metavar="K", type=float, default=1.0,
                        help="simulated seconds per wall second (default 1)")
    parser.add_argument("--sample-rate", metavar="HZ", type=float, default=200.0,
                        help="WIMU sample rate (default 200)")
    parser.add_argument("--orientation", metavar="O", default="+z",
                        help="how the unit is mounted: <up>[,<inward>], e.g. +z or +z,+x "
                             "(default +z)")
    parser.add_argument("--radius", metavar="M", type=float, default=0.0,
                        help="distance of the unit from the rotation axis, metres (default 0)")
    parser.add_argument("--tilt", metavar="DEG", type=float, default=0.0,
                        help="tilt of the table from level, degrees (default 0)")
    parser.add_argument("--truth-out", metavar="PATH", type=Path,
                        help="where to write the drawn unit's truth file (default: a new "
                             "temporary directory, kept after exit)")
    parser.add_argument("--control", metavar="SOCKET", type=Path,
                        help="path of the control socket (default: beside the truth file)")


def _fail(message: str) -> int:
    print(f"wimucal simulate: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    if not args.time_scale > 0:
        return _fail(f"--time-scale {args.time_scale!r}: expected a number > 0")
    if not args.sample_rate > 0:
        return _fail(f"--sample-rate {args.sample_rate!r}: expected a number of Hz > 0")
    if not args.radius >= 0:
        return _fail(f"--radius {args.radius!r}: expected metres >= 0")
    try:
        Mount.parse(args.orientation)
    except OrientationError as exc:
        return _fail(str(exc))
    work_dir = Path(tempfile.mkdtemp(prefix="wimucal-sim-"))
    if args.unit is not None:
        try:
            truth = UnitTruth.from_json(args.unit)
        except (OSError, ValueError) as exc:
            return _fail(f"--unit {args.unit}: {exc}")
        truth_path = args.unit
    else:
        truth = UnitTruth.from_seed(args.seed)
        truth_path = args.truth_out or work_dir / "truth.json"
        truth.save(truth_path)
    control_path = args.control or work_dir / "control.sock"

    stopping = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stopping.set())
    station = SimulatedStation(truth, time_scale=args.time_scale,
                               sample_rate_hz=args.sample_rate, orientation=args.orientation,
                               radius_m=args.radius, tilt_deg=args.tilt, noise_seed=args.seed)
    try:
        station.start()
        station.serve_control(control_path)
        print(json.dumps({"turntable": station.turntable_path,
                          "base_station": station.base_station_path,
                          "truth": str(Path(truth_path).resolve()),
                          "control": str(control_path)}), flush=True)
        while not stopping.wait(0.5):
            pass
    finally:
        station.stop()
        control_path.unlink(missing_ok=True)
    return 0
