"""A whole simulated station: turntable controller and WIMU base station on two ptys.

One SimClock and one TableMotion drive both devices, so what the WIMU senses is what the
table does. The agent opens `turntable_path` and `base_station_path` as it would open the
lab's serial ports. Faults are injected through the methods below, or from another process
through the control socket (`serve_control`, protocol in docs/simulator.md): one command per
line, one JSON object per reply line.

The mount (orientation and radius) is physical: the agent is told it, never asks the
simulator. An operator remounting the unit between runs is `set_mount`.
"""
from __future__ import annotations

import json
import os
import shutil
import socket
import tempfile
import threading
from pathlib import Path

from agent.sim.base_station import SimBaseStation
from agent.sim.clock import SimClock
from agent.sim.motion import TableMotion
from agent.sim.pty import PtyDevice
from agent.sim.turntable import SimTurntable
from agent.sim.wimu import UnitTruth
from app.contracts.orientation import Mount

CONTROL_HELP = ("commands: estop on|off; stall; unplug turntable|base_station; garble on|off|P; "
                "silence on|off; base_station silence on|off; base_station other_unit ID|off; "
                "faults [drop=P] [corrupt=P] [out_of_range=P] [glitch=P]; "
                "mount ORIENTATION [radius=M]; status; help")
_FAULT_KEYS = {"drop": "drop_p", "corrupt": "corrupt_p", "out_of_range": "out_of_range_p",
               "glitch": "glitch_p"}


class ControlError(ValueError):
    """A control command that is not in the protocol; the message says what was expected."""


def _on_off(word: str, command: str) -> bool:
    if word not in ("on", "off"):
        raise ControlError(f"{command} {word!r}: expected 'on' or 'off'")
    return word == "on"


def _number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ControlError(f"{what} {text!r}: expected a number") from None


class SimulatedStation:
    def __init__(self, truth: UnitTruth, *, time_scale: float = 1.0,
                 sample_rate_hz: float = 200.0, orientation: str = "+z", radius_m: float = 0.0,
                 tilt_deg: float = 0.0, noise_seed: int = 0) -> None:
        if not radius_m >= 0:
            raise ValueError(f"radius_m must be >= 0 metres, got {radius_m!r}")
        self.truth = truth
        self.clock = SimClock(time_scale)
        self.motion = TableMotion(self.clock)
        self._turntable_pty = PtyDevice()
        self._base_station_pty = PtyDevice()
        self.turntable = SimTurntable(self._turntable_pty, self.motion, self.clock)
        self.base_station = SimBaseStation(
            self._base_station_pty, self.clock, self.motion, truth, Mount.parse(orientation),
            radius_m=radius_m, tilt_deg=tilt_deg, sample_rate_hz=sample_rate_hz,
            seed=noise_seed)
        self.base_station.before_sampling = self.turntable.run_program_until
        self.turntable_path = self._turntable_pty.path
        self.base_station_path = self._base_station_pty.path
        self.control_path: Path | None = None
        self._control_dir: str | None = None
        self._control_socket: socket.socket | None = None

    # -- life cycle ------------------------------------------------------------------------

    def start(self) -> SimulatedStation:
        self.turntable.start()
        self.base_station.start()
        return self

    def stop(self) -> None:
        """Stop both devices, close their ports and the control socket. Safe to repeat."""
        if self._control_socket is not None:
            self._control_socket.close()
            self._control_socket = None
        if self._control_dir is not None:
            shutil.rmtree(self._control_dir, ignore_errors=True)
            self._control_dir = None
        # Ports first: a device thread blocked writing to a port nobody reads (the agent
        # already closed its end) is released only by the port closing under it.
        self.turntable.unplug()
        self.base_station.unplug()
        self.turntable.stop()

    def __enter__(self) -> SimulatedStation:
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

    # -- faults and the mount --------------------------------------------------------------

    def press_estop(self) -> None:
        self.turntable.press_estop()

    def release_estop(self) -> None:
        self.turntable.release_estop()

    def stall_turntable(self) -> None:
        self.turntable.stall()

    def unplug_turntable(self) -> None:
        self.turntable.unplug()

    def unplug_base_station(self) -> None:
        self.base_station.unplug()

    def garble_turntable(self, fraction: float | bool = True) -> None:
        """Corrupt this fraction of the controller's output lines (True = all, False = none)."""
        fraction = float(fraction)
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"garble fraction {fraction!r}: expected 0..1")
        self.turntable.garble = fraction

    def silence_turntable(self, silent: bool = True) -> None:
        """The controller stops answering and printing (a hung or powered-off NSC-1S)."""
        self.turntable.silent = bool(silent)

    def silence_base_station(self, silent: bool = True) -> None:
        """The base station sends nothing (its WIMU keeps sampling: the counter runs on)."""
        self.base_station.silent = bool(silent)

    def set_other_unit(self, unit_id: int | None) -> None:
        """A second WIMU in range of the base station (at rest), or none."""
        if unit_id is not None and not (0 <= unit_id <= 0xFFFF and unit_id != self.truth.unit_id):
            raise ValueError(f"other unit id {unit_id!r}: expected 0..65535, not the unit's "
                             f"own {self.truth.unit_id}")
        self.base_station.other_unit_id = unit_id

    def set_packet_faults(self, *, drop_p: float | None = None, corrupt_p: float | None = None,
                          out_of_range_p: float | None = None,
                          glitch_p: float | None = None) -> None:
        self.base_station.set_faults(drop_p=drop_p, corrupt_p=corrupt_p,
                                     out_of_range_p=out_of_range_p, glitch_p=glitch_p)

    def set_mount(self, orientation: str, radius_m: float | None = None) -> None:
        """Remount the unit: `orientation` as app.contracts.orientation parses it; radius, m."""
        mount = Mount.parse(orientation)
        if radius_m is not None and not radius_m >= 0:
            raise ValueError(f"radius_m must be >= 0 metres, got {radius_m!r}")
        self.base_station.mount = mount
        if radius_m is not None:
            self.base_station.radius_m = float(radius_m)

    def status(self) -> dict:
        now_s = self.clock.now_s()
        state = self.motion.state_at(now_s)
        return {
            "turntable": self.turntable_path,
            "base_station": self.base_station_path,
            "control": str(self.control_path) if self.control_path else None,
            "time_scale": self.clock.time_scale,
            "sample_rate_hz": self.base_station.sample_rate_hz,
            "sim_time_s": now_s,
            "table_angle_deg": state.angle_deg,
            "table_rate_dps": state.rate_dps,
            "estop": self.turntable.estop_pressed,
            "garble": self.turntable.garble,
            "silent": self.turntable.silent,
            "base_station_silent": self.base_station.silent,
            "other_unit_id": self.base_station.other_unit_id,
            "unplugged": {"turntable": self._turntable_pty.closed,
                          "base_station": self._base_station_pty.closed},
            "orientation": str(self.base_station.mount),
            "radius_m": self.base_station.radius_m,
            "packet_faults": {key: getattr(self.base_station.faults, name)
                              for key, name in _FAULT_KEYS.items()},
            "fault_counts": dict(self.base_station.fault_counts),
            "unit_serial": self.truth.serial,
            "unit_id": self.truth.unit_id,
        }

    # -- the control channel ---------------------------------------------------------------

    def control(self, line: str) -> dict:
        """Run one control command; the reply {"ok": true, ...} or {"ok": false, "error": ...}."""
        try:
            return {"ok": True, **(self._control(line.split()) or {})}
        except (ControlError, ValueError) as exc:
            return {"ok": False, "error": str(exc)}

    def _control(self, words: list[str]) -> dict | None:
        if not words:
            raise ControlError(f"empty command; {CONTROL_HELP}")
        command, args = words[0].lower(), words[1:]
        if command == "status" and not args:
            return self.status()
        if command == "help":
            return {"help": CONTROL_HELP}
        if command == "estop" and len(args) == 1:
            (self.press_estop if _on_off(args[0], command) else self.release_estop)()
        elif command == "stall" and not args:
            self.stall_turntable()
        elif command == "unplug" and args in (["turntable"], ["base_station"]):
            (self.unplug_turntable if args[0] == "turntable" else self.unplug_base_station)()
        elif command == "garble" and len(args) == 1:
            self.garble_turntable(_on_off(args[0], command) if args[0] in ("on", "off")
                                  else _number(args[0], "garble fraction"))
        elif command == "silence" and len(args) == 1:
            self.silence_turntable(_on_off(args[0], command))
        elif command == "base_station" and len(args) == 2 and args[0] == "silence":
            self.silence_base_station(_on_off(args[1], "base_station silence"))
        elif command == "base_station" and len(args) == 2 and args[0] == "other_unit":
            self.set_other_unit(None if args[1] == "off"
                                else int(_number(args[1], "other unit id")))
        elif command == "faults" and args:
            self.set_packet_faults(**self._keywords(args, _FAULT_KEYS, "faults"))
        elif command == "mount" and args:
            options = self._keywords(args[1:], {"radius": "radius_m"}, "mount")
            self.set_mount(args[0], **options)
        else:
            raise ControlError(f"{' '.join(words)!r}: not a control command; {CONTROL_HELP}")
        return None

    @staticmethod
    def _keywords(args: list[str], names: dict[str, str], command: str) -> dict[str, float]:
        options = {}
        for arg in args:
            key, sep, value = arg.partition("=")
            if not sep or key not in names:
                raise ControlError(f"{command} {arg!r}: expected KEY=NUMBER with KEY one of "
                                   f"{', '.join(names)}")
            options[names[key]] = _number(value, key)
        return options

    def serve_control(self, path: str | os.PathLike | None = None) -> Path:
        """Listen for control commands on a Unix-domain socket; returns its path.

        Without a path the socket goes in a fresh private temporary directory, removed at
        stop(). Each connection may send many commands; each gets one reply line.
        """
        if path is None:
            self._control_dir = tempfile.mkdtemp(prefix="wimucal-sim-")
            path = Path(self._control_dir) / "control.sock"
        self.control_path = Path(path)
        server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        server.bind(str(self.control_path))
        server.listen()
        self._control_socket = server
        threading.Thread(target=self._accept, args=(server,), name="sim-control",
                         daemon=True).start()
        return self.control_path

    def _accept(self, server: socket.socket) -> None:
        while True:
            try:
                connection, _ = server.accept()
            except OSError:
                return  # the socket was closed: the station stopped
            threading.Thread(target=self._converse, args=(connection,), name="sim-control-conn",
                             daemon=True).start()

    def _converse(self, connection: socket.socket) -> None:
        with connection, connection.makefile("rw", encoding="utf-8", newline="\n") as stream:
            for line in stream:
                if line.strip():
                    stream.write(json.dumps(self.control(line)) + "\n")
                    stream.flush()


def send_control(path: str | os.PathLike, line: str, timeout_s: float = 5.0) -> dict:
    """Send one command to a running simulator's control socket; its decoded reply."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as client:
        client.settimeout(timeout_s)
        client.connect(str(path))
        with client.makefile("rw", encoding="utf-8", newline="\n") as stream:
            stream.write(line.strip() + "\n")
            stream.flush()
            reply = stream.readline()
    if not reply:
        raise ConnectionError(f"simulator control {path}: closed without a reply")
    return json.loads(reply)
