"""Paths in imports are confined: every archive a hostile or careless tool could build is
refused with a 422 naming the member, nothing lands outside the temporary directory, and
nothing is stored."""
from __future__ import annotations

import io
import zipfile

import pytest
from sqlalchemy import func, select

from app.models import AuditEvent, Device, Run, Station
from app.services import Invalid, imports
from tests.security.archives import (
    CHAR_DEVICE,
    FIFO,
    SYMLINK,
    run_dir_members,
    unix_member,
    write_quick_run_dir,
    zip_members,
)


@pytest.fixture
def members(tmp_path) -> list[tuple[str, bytes]]:
    return run_dir_members(write_quick_run_dir(tmp_path / "run"))


def _zip_bomb() -> bytes:
    # 300 MiB of zeros deflate to ~300 kB: the declared size gives it away before unpacking.
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        with archive.open("step_000.csv", "w", force_zip64=True) as member:
            chunk = b"0" * (1024 * 1024)
            for _ in range(imports.MAX_UNCOMPRESSED_BYTES // len(chunk) + 1):
                member.write(chunk)
    return buffer.getvalue()


def _lying_sizes(members) -> bytes:
    # The central directory claims run.json is 16 bytes; zipfile stops at the claim, so the
    # member fails its CRC check instead of unpacking past it.
    data = bytearray(zip_members(members))
    central = data.find(b"PK\x01\x02")
    while data[central + 46:central + 46 + len(b"run.json")] != b"run.json":
        central = data.find(b"PK\x01\x02", central + 4)
    data[central + 24:central + 28] = (16).to_bytes(4, "little")  # uncompressed size
    return bytes(data)


# (case, archive from the valid members, what the refusal names)
HOSTILE = [
    ("absolute path", lambda m: zip_members([*m, ("/etc/cron.d/x", b"boom")]),
     "'/etc/cron.d/x' is an absolute path"),
    ("drive letter", lambda m: zip_members([*m, ("C:/x.csv", b"")]), "is an absolute path"),
    ("parent escape", lambda m: zip_members([*m, ("../escaped.csv", b"boom")]),
     "'../escaped.csv' has an empty, '.' or '..' path component"),
    ("parent inside folder", lambda m: zip_members(
        [(f"run/{n}", c) for n, c in m] + [("run/../../x", b"")]), "'..' path component"),
    ("backslash", lambda m: zip_members([*m, ("..\\evil.csv", b"")]), "contains a backslash"),
    ("symlink", lambda m: zip_members([*m, (unix_member("step_009.csv", SYMLINK),
                                            b"/etc/passwd")]), "is a symbolic link"),
    ("symlinked run.json", lambda m: zip_members(
        [(unix_member("run.json", SYMLINK) if n == "run.json" else n, c) for n, c in m]),
     "'run.json' is a symbolic link"),
    ("device file", lambda m: zip_members([*m, (unix_member("tty", CHAR_DEVICE), b"")]),
     "is a device file"),
    ("fifo", lambda m: zip_members([*m, (unix_member("fifo", FIFO), b"")]), "is a FIFO"),
    ("nested folder", lambda m: zip_members([(f"a/b/{n}", c) for n, c in m]),
     "nested or several folders (a/b)"),
    ("two folders", lambda m: zip_members([(f"a/{n}", c) for n, c in m] + [("b/x", b"")]),
     "nested or several folders (a, b)"),
    ("root and folder", lambda m: zip_members([*m, ("extra/step_000.csv", b"")]),
     "nested or several folders (extra)"),
    ("name not in run.json", lambda m: zip_members([*m, ("report.md", b"# hi")]),
     "'report.md' is not named in run.json"),
    ("duplicate member", lambda m: zip_members([*m, m[-1]]), "appears more than once"),
    ("no run.json", lambda m: zip_members([x for x in m if x[0] != "run.json"]),
     "archive has no run.json"),
    ("too many members", lambda m: zip_members(
        [(f"f{i}", b"") for i in range(imports.MAX_MEMBERS + 1)]),
     f"expected at most {imports.MAX_MEMBERS}"),
    ("zip bomb", lambda m: _zip_bomb(), "unpacks to"),
    ("lying member size", _lying_sizes, "'run.json' cannot be read"),
    ("not a zip", lambda m: b"PK\x03\x04 this is not really a zip", "not a zip archive"),
    ("empty upload", lambda m: b"", "not a zip archive"),
    ("tar, not zip", lambda m: b"ustar\x00" + b"\x00" * 500, "not a zip archive"),
]


@pytest.mark.parametrize("case, build, expected", HOSTILE, ids=[h[0] for h in HOSTILE])
def test_hostile_archive_is_refused_and_nothing_escapes(tmp_path, members, case, build,
                                                        expected):
    unpack_into = tmp_path / "deep" / "unpack"
    unpack_into.mkdir(parents=True)
    with pytest.raises(Invalid) as refused:
        imports.read_archive(build(members), unpack_into)
    assert expected in refused.value.message
    assert refused.value.status == 422
    escaped = [p for p in tmp_path.rglob("*") if p != unpack_into.parent and not
               p.is_relative_to(unpack_into) and not p.is_relative_to(tmp_path / "run")]
    assert escaped == []


def test_oversized_upload_is_413():
    too_large = b"\0" * (imports.MAX_ARCHIVE_BYTES + 1)
    with pytest.raises(imports.ArchiveTooLarge) as refused:
        imports.read_archive(too_large, None)
    assert refused.value.status == 413 and "more than" in refused.value.message


@pytest.mark.parametrize("case", ["symlink", "parent escape", "zip bomb", "name not in run.json"])
def test_refused_over_http_stores_nothing(client_as, session_factory, members, case):
    build = next(h[1] for h in HOSTILE if h[0] == case)
    with session_factory() as session:
        before = [session.scalar(select(func.count()).select_from(m))
                  for m in (Run, Device, Station, AuditEvent)]
    response = client_as("operator").post(
        "/api/v1/imports", files={"archive": ("x.zip", build(members), "application/zip")})
    assert response.status_code == 422
    assert "archive" in response.json()["detail"]
    with session_factory() as session:
        after = [session.scalar(select(func.count()).select_from(m))
                 for m in (Run, Device, Station, AuditEvent)]
    assert after == before
