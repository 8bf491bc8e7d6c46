"""Run directories and zip archives for the import tests: a valid quick-profile run, and
archives built member by member so a test can put anything in one (links, '..', devices)."""
from __future__ import annotations

import io
import stat
import zipfile
from pathlib import Path

from app.contracts.rundir import RunDirWriter
from tests.fixtures.run_data import QUICK_RATES_DPS, quick_header, quick_step


def write_quick_run_dir(path: Path, serial: str = "WIMU-IMP1", seed: int = 0) -> Path:
    """A complete quick-profile run directory as the agent's capture writes it."""
    header = {k: v for k, v in quick_header(serial).items() if k != "steps"}
    writer = RunDirWriter(path, header)
    for index in range(len(QUICK_RATES_DPS)):
        step = quick_step(index, seed)
        writer.write_step(step["index"], step["commanded_rate_dps"], step["t_s"],
                          step["table_rate_dps"], step["codes"], dwell_s=1.0)
    return path


def run_dir_members(path: Path, folder: str = "") -> list[tuple[str, bytes]]:
    """(archive name, content) of every file of a run directory, optionally in a folder."""
    return [(f"{folder}{p.name}", p.read_bytes()) for p in sorted(path.iterdir()) if p.is_file()]


def zip_members(members: list[tuple[str | zipfile.ZipInfo, bytes]]) -> bytes:
    """A zip of exactly these members, names and attributes as given."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, content in members:
            archive.writestr(name, content)
    return buffer.getvalue()


def unix_member(name: str, mode: int) -> zipfile.ZipInfo:
    """A member carrying a Unix file type and permissions, as `zip -y` stores a symlink."""
    info = zipfile.ZipInfo(name)
    info.create_system = 3
    info.external_attr = mode << 16
    return info


SYMLINK = stat.S_IFLNK | 0o777
CHAR_DEVICE = stat.S_IFCHR | 0o666
FIFO = stat.S_IFIFO | 0o644
