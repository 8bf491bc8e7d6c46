"""The run directory: what the capture writes and `wimucal analyze` reads.

    RUN_DIR/run.json       header (format "wimucal-run/1")
    RUN_DIR/step_NNN.csv   t_s,table_rate_dps,<channel>,... one row per accepted sample

Any tool that writes this layout is a valid source (docs/run-directory.md). Every file is
written to a temporary name and renamed, so a crash never leaves half a step or header.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np

FORMAT = "wimucal-run/1"
# "azimuth": the validation program; each step is one move-and-pause segment, every sample kept.
# "static": the table at rest (one static position of a unit plan: gravity is the stimulus).
STIMULI = ("rate", "centripetal", "azimuth", "static")


class RunDirError(ValueError):
    """The run directory is not in the documented format; the message names file and line."""


@dataclass(frozen=True)
class Channel:
    name: str
    kind: str
    unit: str


@dataclass(frozen=True)
class StepData:
    index: int
    commanded_rate_dps: float
    t_s: np.ndarray             # float64, seconds
    table_rate_dps: np.ndarray  # float64, the rate the controller reported
    codes: np.ndarray           # int64, shape (samples, channels)


@dataclass(frozen=True)
class RunData:
    path: Path
    header: dict[str, Any]
    channels: list[Channel]
    steps: list[StepData]

    def channel_index(self, name: str) -> int:
        for i, channel in enumerate(self.channels):
            if channel.name == name:
                return i
        known = ", ".join(c.name for c in self.channels)
        raise RunDirError(f"{self.path / 'run.json'}: no channel {name!r}; the run has: {known}")


def step_file_name(index: int) -> str:
    return f"step_{index:03d}.csv"


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_header(path: Path, header: dict[str, Any]) -> None:
    """RUN_DIR/run.json, atomically."""
    write_atomic(Path(path) / "run.json", json.dumps(header, indent=2) + "\n")


def format_step_csv(channel_names: list[str], t_s: np.ndarray, table_rate_dps: np.ndarray,
                    codes: np.ndarray) -> str:
    lines = [",".join(["t_s", "table_rate_dps", *channel_names])]
    for t, rate, row in zip(t_s.tolist(), table_rate_dps.tolist(), codes.tolist(), strict=True):
        lines.append(f"{t:.6f},{rate:.4f}," + ",".join(str(int(c)) for c in row))
    return "\n".join(lines) + "\n"


class RunDirWriter:
    """Writes a run directory step by step; the header is rewritten after every step."""

    def __init__(self, path: Path, header: dict[str, Any]) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.header = {"format": FORMAT, **header, "steps": []}
        self.channel_names = [c["name"] for c in self.header["channels"]]
        self._write_header()

    def _write_header(self) -> None:
        write_header(self.path, self.header)

    def write_step(self, index: int, commanded_rate_dps: float, t_s: np.ndarray,
                   table_rate_dps: np.ndarray, codes: np.ndarray, **extra: Any) -> Path:
        name = step_file_name(index)
        write_atomic(self.path / name,
                     format_step_csv(self.channel_names, t_s, table_rate_dps, codes))
        self.header["steps"] = [s for s in self.header["steps"] if s["index"] != index]
        self.header["steps"].append(
            {"index": index, "commanded_rate_dps": commanded_rate_dps, "file": name, **extra})
        self.header["steps"].sort(key=lambda s: s["index"])
        self._write_header()
        return self.path / name

    def update(self, **fields: Any) -> None:
        self.header.update(fields)
        self._write_header()


def _require(header: dict[str, Any], key: str, where: Path) -> Any:
    if key not in header:
        raise RunDirError(f"{where}: missing field {key!r}")
    return header[key]


def _is_number(value: Any) -> TypeGuard[float]:
    # bool is an int to Python, never a quantity here; NaN/Infinity are valid JSON to json.
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value))


def _read_text(where: Path, missing: str) -> str:
    try:
        return where.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RunDirError(f"{where}: no such file{missing}") from None
    except UnicodeDecodeError as exc:
        raise RunDirError(f"{where}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise RunDirError(f"{where}: cannot be read ({exc.strerror})") from None


def _check_channels(channels: Any, where: Path) -> None:
    if not isinstance(channels, list) or not channels:
        raise RunDirError(f"{where}: channels must be a non-empty list of "
                          "{name, kind, unit} objects")
    names = set()
    for i, ch in enumerate(channels):
        if not (isinstance(ch, dict) and all(isinstance(ch.get(k), str) and ch.get(k)
                                             for k in ("name", "kind", "unit"))):
            raise RunDirError(f"{where}: channels[{i}] needs text fields name, kind and unit")
        if ch["name"] in names or ch["name"] in ("t_s", "table_rate_dps"):
            raise RunDirError(f"{where}: channels[{i}]: name {ch['name']!r} is used twice")
        names.add(ch["name"])


def _check_steps(steps: Any, where: Path) -> None:
    if not isinstance(steps, list):
        raise RunDirError(f"{where}: steps must be a list of "
                          "{index, commanded_rate_dps, file} objects")
    indices = set()
    for i, step in enumerate(steps):
        if not isinstance(step, dict) or not {"index", "commanded_rate_dps", "file"} <= step.keys():
            raise RunDirError(f"{where}: steps[{i}] needs index, commanded_rate_dps and file")
        index = step["index"]
        if not isinstance(index, int) or isinstance(index, bool) or index < 0:
            raise RunDirError(f"{where}: steps[{i}].index {index!r}: expected a whole "
                              "number >= 0")
        if index in indices:
            raise RunDirError(f"{where}: steps[{i}].index {index} appears twice")
        indices.add(index)
        if not _is_number(step["commanded_rate_dps"]):
            raise RunDirError(f"{where}: steps[{i}].commanded_rate_dps "
                              f"{step['commanded_rate_dps']!r}: expected a finite number")
        name = step["file"]
        if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
            raise RunDirError(f"{where}: steps[{i}].file {name!r}: expected a plain file name "
                              "inside the run directory")


def read_header(path: Path) -> dict[str, Any]:
    where = Path(path) / "run.json"
    text = _read_text(where, "; a run directory holds run.json")
    try:
        header = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RunDirError(f"{where}:{exc.lineno}: not valid JSON ({exc.msg})") from None
    except (ValueError, RecursionError):
        raise RunDirError(f"{where}: not valid JSON (a number or nesting too large)") from None
    if not isinstance(header, dict):
        raise RunDirError(f"{where}: expected a JSON object")
    fmt = _require(header, "format", where)
    if fmt != FORMAT:
        raise RunDirError(f"{where}: format {fmt!r}; expected {FORMAT!r}")
    stimulus = _require(header, "stimulus", where)
    if not isinstance(stimulus, str) or stimulus not in STIMULI:
        raise RunDirError(f"{where}: stimulus {stimulus!r}; expected one of {STIMULI}")
    if stimulus == "centripetal":
        radius_m = header.get("radius_m")
        if not _is_number(radius_m) or not radius_m > 0:
            raise RunDirError(f"{where}: a centripetal run needs radius_m > 0, got {radius_m!r}")
        sign = header.get("centripetal_sign")
        if isinstance(sign, bool) or sign not in (1, -1):
            raise RunDirError(f"{where}: centripetal_sign must be 1 or -1")
    for key in ("device_serial", "sample_rate_hz", "channels", "steps"):
        _require(header, key, where)
    if not isinstance(header["device_serial"], str) or not header["device_serial"].strip():
        raise RunDirError(f"{where}: device_serial must be non-empty text")
    if not _is_number(header["sample_rate_hz"]) or not header["sample_rate_hz"] > 0:
        raise RunDirError(f"{where}: sample_rate_hz {header['sample_rate_hz']!r}: expected a "
                          "number > 0")
    _check_channels(header["channels"], where)
    _check_steps(header["steps"], where)
    return header


def _parse_step_csv(where: Path, expected_header: list[str]) -> np.ndarray:
    lines = _read_text(where, " (named in run.json)").splitlines()
    if not lines or lines[0].strip().split(",") != expected_header:
        got = lines[0] if lines else "(empty file)"
        raise RunDirError(f"{where}:1: header {got!r}; expected {','.join(expected_header)!r}")
    width = len(expected_header)
    if len(lines) == 1:
        return np.empty((0, width))
    try:
        table = np.loadtxt(lines[1:], delimiter=",", ndmin=2, dtype=np.float64)
    except ValueError:
        table = None
    if table is None or table.shape[1] != width:
        for lineno, line in enumerate(lines[1:], start=2):
            fields = line.split(",")
            if len(fields) != width:
                raise RunDirError(f"{where}:{lineno}: {len(fields)} fields; expected {width}")
            for name, value in zip(expected_header, fields, strict=True):
                try:
                    float(value)
                except ValueError:
                    raise RunDirError(
                        f"{where}:{lineno}: {name} = {value!r} is not a number") from None
        raise RunDirError(f"{where}: malformed CSV")
    if not np.all(np.isfinite(table)):
        row = int(np.argwhere(~np.isfinite(table))[0][0])
        raise RunDirError(f"{where}:{row + 2}: value is not finite")
    return table


def read_run_dir(path: Path) -> RunData:
    path = Path(path)
    header = read_header(path)
    channels = [Channel(c["name"], c["kind"], c["unit"]) for c in header["channels"]]
    expected = ["t_s", "table_rate_dps", *(c.name for c in channels)]
    steps = []
    for entry in header["steps"]:
        where = path / entry["file"]
        table = _parse_step_csv(where, expected)
        codes = table[:, 2:]
        rounded = np.rint(codes)
        if codes.size and np.abs(codes).max() >= 2**31:
            row = int(np.argwhere(np.abs(codes) >= 2**31)[0][0])
            raise RunDirError(f"{where}:{row + 2}: raw code out of range (|code| < 2^31)")
        if not np.array_equal(codes, rounded):
            row = int(np.argwhere(codes != rounded)[0][0])
            raise RunDirError(f"{where}:{row + 2}: raw codes must be integers")
        steps.append(StepData(index=entry["index"],
                              commanded_rate_dps=float(entry["commanded_rate_dps"]),
                              t_s=table[:, 0].copy(), table_rate_dps=table[:, 1].copy(),
                              codes=rounded.astype(np.int64)))
    steps.sort(key=lambda s: s.index)
    return RunData(path=path, header=header, channels=channels, steps=steps)
