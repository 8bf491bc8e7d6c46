"""Import of a run directory from a zip archive: unpacked confined, read, stored as a run.

The archive holds the documented layout (docs/run-directory.md) and nothing else: `run.json`
and the step files it names, at the top of the archive or inside one folder. Each member is
checked before a byte is written (a plain relative name, a regular file, no duplicates), the
archive's size and member count are bounded, and the directory is then read by
app/contracts/rundir.py's reader, the same one `wimucal analyze` uses. The run is stored through the
run services in the caller's transaction, so a refused archive stores nothing
(docs/import.md).
"""
from __future__ import annotations

import hashlib
import math
import re
import stat
import tempfile
import zipfile
import zlib
from collections import Counter
from io import BytesIO
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.contracts.rundir import RunData, RunDirError, read_header, read_run_dir
from app.models import AuditEvent, Run
from app.services import Conflict, Invalid, NotFound, ServiceError, audit, runs, stations

# A capture of the longest profile is a few MB of CSV; these leave an order of magnitude.
MAX_ARCHIVE_BYTES = 64 * 1024 * 1024
MAX_UNCOMPRESSED_BYTES = 256 * 1024 * 1024
MAX_MEMBERS = 1 + 1_000             # run.json and up to 1000 step files
MAX_HEADER_BYTES = 1024 * 1024      # run.json is kept whole in the run's row
MAX_HEADER_DEPTH = 32               # channels[i].name is three levels deep
HEADER_NAME = "run.json"
# The pseudo-station of runs imported without a station name (docs/import.md).
IMPORT_STATION = "import"
DRIVE_LETTER = re.compile(r"^[A-Za-z]:")
LAYOUT_HINT = ("an archive holds only run.json and the step files it names, at its top or in "
               "one folder (`wimucal import RUN_DIR` builds one)")


class ArchiveTooLarge(ServiceError):
    status = 413


def _name_problem(name: str) -> str | None:
    if "\\" in name:
        return "contains a backslash; expected '/' separators"
    if name.startswith("/") or DRIVE_LETTER.match(name):
        return "is an absolute path; expected a name relative to the run directory"
    parts = name.rstrip("/").split("/")
    if any(part in ("", ".", "..") for part in parts):
        return "has an empty, '.' or '..' path component; paths must stay inside the archive"
    return None


def _type_problem(info: zipfile.ZipInfo) -> str | None:
    # Unix zips keep st_mode in the high 16 bits; DOS-made zips, and writers that keep only
    # the permissions (Python's writestr), leave the file type 0: a plain file.
    mode = info.external_attr >> 16
    if info.create_system != 3 or stat.S_IFMT(mode) == 0:
        return None
    if stat.S_ISREG(mode) or (stat.S_ISDIR(mode) and info.is_dir()):
        return None
    kind = ("a symbolic link" if stat.S_ISLNK(mode) else
            "a device file" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else
            "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else
            f"of file type {stat.S_IFMT(mode):o}")
    return f"is {kind}; expected regular files only"


def _confined_members(archive: zipfile.ZipFile) -> dict[str, zipfile.ZipInfo]:
    """Plain file name -> member, after every check on names, types, counts and sizes."""
    infos = archive.infolist()
    if len(infos) > MAX_MEMBERS:
        raise Invalid(f"archive has {len(infos)} members; expected at most {MAX_MEMBERS} "
                      f"(run.json and the step files)")
    declared_bytes = sum(info.file_size for info in infos)
    if declared_bytes > MAX_UNCOMPRESSED_BYTES:
        # zipfile stops reading a member at its declared size, so this bound holds.
        raise Invalid(f"archive unpacks to {declared_bytes} bytes; expected at most "
                      f"{MAX_UNCOMPRESSED_BYTES} (a run directory is a few MB)")
    duplicates = sorted(n for n, count in Counter(i.filename for i in infos).items() if count > 1)
    if duplicates:
        raise Invalid(f"archive member {duplicates[0]!r} appears more than once")
    files = [info for info in infos if not info.is_dir()]
    for info in infos:
        problem = _name_problem(info.filename) or _type_problem(info)
        if problem:
            raise Invalid(f"archive member {info.filename!r} {problem}")
        if info.flag_bits & 0x1:
            raise Invalid(f"archive member {info.filename!r} is encrypted; expected plain files")
    folders = {info.filename.rstrip("/") for info in infos if info.is_dir()}
    folders |= {info.filename.rsplit("/", 1)[0] for info in files if "/" in info.filename}
    nested = next((f for f in sorted(folders) if "/" in f), None)
    if nested is not None or len(folders) > 1 or (folders and any("/" not in i.filename
                                                                  for i in files)):
        where = nested or ", ".join(sorted(folders))
        raise Invalid(f"archive has nested or several folders ({where}); {LAYOUT_HINT}")
    return {info.filename.rsplit("/", 1)[-1]: info for info in files}


def _reader_error(exc: Exception, directory: Path) -> Invalid:
    """The reader's message with the temporary directory taken out: 'run.json:3: ...'."""
    message = str(exc).replace(f"{directory}/", "").replace(str(directory), "archive")
    return Invalid(message)


def _read_layout(read, directory: Path):
    try:
        return read(directory)
    except RunDirError as exc:
        raise _reader_error(exc, directory) from None
    except (TypeError, ValueError, KeyError, AttributeError, RecursionError) as exc:
        # The reader assumes some field types it does not check (reported in docs/import.md);
        # an archive must still get a 422 that says what was wrong, never a 500.
        raise Invalid(f"{HEADER_NAME}: not in the documented layout "
                      f"({exc.__class__.__name__}: {str(exc)[:200]})") from None


def _extract(archive: zipfile.ZipFile, info: zipfile.ZipInfo, target: Path) -> bytes:
    try:
        data = archive.read(info)
    except (zipfile.BadZipFile, NotImplementedError, zlib.error, EOFError) as exc:
        raise Invalid(f"archive member {info.filename!r} cannot be read ({exc}); expected a "
                      "stored or deflated, unencrypted zip member") from None
    with open(target, "xb") as fh:  # "x": never follow or overwrite anything already there
        fh.write(data)
    return data


def _step_file_names(header: dict[str, Any]) -> list[str]:
    names = []
    for i, step in enumerate(header["steps"]):
        if not isinstance(step["file"], str):
            raise Invalid(f"{HEADER_NAME}: steps[{i}].file {step['file']!r}: expected a file "
                          "name")
        names.append(step["file"])
    return names


def _check_json_values(value: Any, where: str, depth: int = 0) -> None:
    """PostgreSQL's JSON columns refuse NaN and Infinity, and nothing in a header nests deep:
    say where such a value is instead of failing in the database or the renderer."""
    if depth > MAX_HEADER_DEPTH:
        raise Invalid(f"{HEADER_NAME}: {where} nests deeper than {MAX_HEADER_DEPTH} levels")
    if isinstance(value, float) and not math.isfinite(value):
        raise Invalid(f"{HEADER_NAME}: {where} is {value!r}; expected a finite number or null")
    items = value.items() if isinstance(value, dict) else enumerate(value) \
        if isinstance(value, list) else ()
    for key, item in items:
        _check_json_values(item, f"{where}.{key}" if isinstance(key, str) else f"{where}[{key}]",
                           depth + 1)


def read_archive(data: bytes, directory: Path) -> tuple[RunData, str]:
    """The run directory in the archive, unpacked into `directory`, and its content SHA-256."""
    if len(data) > MAX_ARCHIVE_BYTES:
        raise ArchiveTooLarge(f"archive of more than {MAX_ARCHIVE_BYTES} bytes; a run "
                              "directory zips to a few MB")
    try:
        archive = zipfile.ZipFile(BytesIO(data))
    except (zipfile.BadZipFile, EOFError, ValueError) as exc:
        raise Invalid(f"not a zip archive ({exc}); expected a zip of a run directory") from None
    with archive:
        members = _confined_members(archive)
        if HEADER_NAME not in members:
            raise Invalid(f"archive has no {HEADER_NAME}; {LAYOUT_HINT}")
        if members[HEADER_NAME].file_size > MAX_HEADER_BYTES:
            raise Invalid(f"{HEADER_NAME} is {members[HEADER_NAME].file_size} bytes; expected "
                          f"at most {MAX_HEADER_BYTES}")
        contents = {HEADER_NAME: _extract(archive, members[HEADER_NAME],
                                          directory / HEADER_NAME)}
        header = _read_layout(read_header, directory)
        _check_json_values(header, "header")
        step_names = _step_file_names(header)
        stray = sorted(set(members) - {HEADER_NAME, *step_names})
        if stray:
            raise Invalid(f"archive member {stray[0]!r} is not named in {HEADER_NAME}; "
                          f"{LAYOUT_HINT}")
        for name in sorted(set(step_names) & set(members)):
            contents[name] = _extract(archive, members[name], directory / name)
    run_data = _read_layout(read_run_dir, directory)
    repeated = sorted(i for i, n in Counter(s.index for s in run_data.steps).items() if n > 1)
    if repeated:
        raise Invalid(f"{HEADER_NAME}: step index {repeated[0]} appears more than once")
    digest = hashlib.sha256()
    for name in sorted(contents):
        digest.update(f"{name}\0{len(contents[name])}\0".encode())
        digest.update(contents[name])
    return run_data, digest.hexdigest()


def _previous_import(session: Session, content_sha256: str) -> AuditEvent | None:
    # Imports are rare (older captures), so scanning their audit events is cheap and needs
    # no JSON query that SQLite and PostgreSQL would spell differently.
    events = session.scalars(select(AuditEvent).where(AuditEvent.action == "import"))
    return next((e for e in events if (e.detail or {}).get("content_sha256") == content_sha256),
                None)


def _text_field(header: dict[str, Any], key: str, given: str | None) -> str:
    value = given if given else header.get(key)
    if not isinstance(value, str) or not value:
        raise Invalid(f"{HEADER_NAME} has no {key!r} text and none was given: send the "
                      f"{key} form field")
    return value


def _radius_m(header: dict[str, Any]) -> float | None:
    radius_m = header.get("radius_m")
    if radius_m is None:
        return None
    if isinstance(radius_m, bool) or not isinstance(radius_m, (int, float)):
        raise Invalid(f"{HEADER_NAME}: radius_m {radius_m!r}: expected a number of metres "
                      "or null")
    return float(radius_m)


def _import_station(session: Session, station_name: str | None) -> str:
    if station_name:
        return stations.get_station(session, station_name).name
    try:
        return stations.get_station(session, IMPORT_STATION).name
    except NotFound:
        # Its token is never shown, so no agent can ever connect as this station.
        station, _token = stations.create_station(session, IMPORT_STATION)
        return station.name


def import_archive(session: Session, data: bytes, *, archive_name: str, actor: str,
                   station_name: str | None = None, profile_name: str | None = None,
                   orientation: str | None = None, kind: str = "calibration") -> Run:
    """Store the archive's run directory as a completed, analysed run; raises ServiceError."""
    with tempfile.TemporaryDirectory(prefix="wimucal-import-") as tmp:
        run_data, content_sha256 = read_archive(data, Path(tmp))
    previous = _previous_import(session, content_sha256)
    if previous is not None:
        raise Conflict(f"this run directory was already imported as {previous.subject} "
                       f"(by {previous.actor}); an import is stored once")
    header = run_data.header
    if not isinstance(header["device_serial"], str):
        raise Invalid(f"{HEADER_NAME}: device_serial {header['device_serial']!r}: expected text")
    run = runs.create_run(
        session, station_name=_import_station(session, station_name),
        device_serial=header["device_serial"],
        profile_name=_text_field(header, "profile", profile_name),
        orientation=_text_field(header, "orientation", orientation),
        radius_m=_radius_m(header), operator=actor, kind=kind, actor=actor)
    runs.mark_started(session, run.id, header)
    entries = {int(entry["index"]): entry for entry in header["steps"]}
    for step in run_data.steps:
        extra = {k: v for k, v in entries[step.index].items()
                 if k not in ("index", "commanded_rate_dps", "file")}
        runs.store_step(session, run.id, index=step.index,
                        commanded_rate_dps=step.commanded_rate_dps, t_s=step.t_s,
                        table_rate_dps=step.table_rate_dps, codes=step.codes,
                        extra=extra or None)
    runs.finish_run(session, run.id, "completed", None)
    audit.record(session, actor, "import", f"run:{run.id}",
                 {"archive": archive_name[:200], "content_sha256": content_sha256,
                  "steps": len(run_data.steps)})
    return run
