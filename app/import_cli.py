"""`wimucal import RUN_DIR --server URL --user NAME`: zip a run directory and upload it.

An import writes, and API tokens only read (docs/security.md), so the command logs in as an
operator (or admin) with a password, sends the session's CSRF token with the upload and logs
out. The directory is read locally first, so a malformed file is reported with its line
before anything is sent; only run.json and the step files it names go into the archive.
"""
from __future__ import annotations

import argparse
import getpass
import io
import sys
import zipfile
from pathlib import Path
from typing import get_args

import httpx

from app.auth.csrf import CSRF_HEADER
from app.contracts.rundir import RunDirError, read_run_dir
from app.schemas import RunKind

UPLOAD_TIMEOUT_S = 120.0  # the server analyses the run before it answers


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, help="the run directory (run.json, step_NNN.csv)")
    parser.add_argument("--server", required=True, help="the server's base URL, e.g. "
                        "http://127.0.0.1:8000")
    parser.add_argument("--user", required=True, help="an operator or admin username")
    parser.add_argument("--password-stdin", action="store_true",
                        help="read the password from the first line of stdin (else prompt)")
    parser.add_argument("--station", help="a known station; default: the pseudo-station "
                        "'import'")
    parser.add_argument("--profile", help="overrides run.json's profile")
    parser.add_argument("--orientation", help="overrides run.json's orientation, e.g. +z")
    parser.add_argument("--kind", choices=get_args(RunKind), default="calibration")


def build_archive(run_dir: Path) -> bytes:
    """A zip of run.json and the step files it names; RunDirError if the directory is bad."""
    run_data = read_run_dir(run_dir)
    names = ["run.json", *(entry["file"] for entry in run_data.header["steps"])]
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name in names:
            archive.write(run_dir / name, arcname=name)
    return buffer.getvalue()


class ImportFailed(Exception):
    """The server refused the login or the import; the message is its answer."""


def _detail(response: httpx.Response) -> str:
    try:
        return f"{response.status_code}: {response.json()['detail']}"
    except (ValueError, KeyError, TypeError):
        return f"{response.status_code}: {response.text[:500]}"


def upload(client: httpx.Client, archive: bytes, archive_name: str, username: str,
           password: str, fields: dict[str, str]) -> dict:
    """Log in on `client` (base URL set), upload the archive, log out; the stored run."""
    login = client.post("/login", data={"username": username, "password": password},
                        headers={"Accept": "application/json"})
    if login.status_code != 200:
        raise ImportFailed(f"login refused: {_detail(login)}")
    csrf = {CSRF_HEADER: login.json()["csrf_token"]}
    try:
        response = client.post("/api/v1/imports", headers=csrf, data=fields,
                               files={"archive": (archive_name, archive, "application/zip")})
    finally:
        client.post("/logout", headers=csrf)
    if response.status_code != 201:
        raise ImportFailed(f"import refused: {_detail(response)}")
    return response.json()


def run(args: argparse.Namespace) -> int:
    try:
        archive = build_archive(args.run_dir)
    except RunDirError as exc:
        print(f"wimucal import: {exc}", file=sys.stderr)
        return 2
    password = (sys.stdin.readline().rstrip("\r\n") if args.password_stdin
                else getpass.getpass(f"password for {args.user}: "))
    fields = {key: value for key, value in (("station", args.station), ("profile", args.profile),
                                             ("orientation", args.orientation),
                                             ("kind", args.kind)) if value}
    try:
        with httpx.Client(base_url=args.server, timeout=UPLOAD_TIMEOUT_S) as client:
            stored = upload(client, archive, f"{args.run_dir.resolve().name}.zip", args.user,
                            password, fields)
    except (ImportFailed, httpx.HTTPError) as exc:
        print(f"wimucal import: {exc}", file=sys.stderr)
        return 1
    print(f"imported {args.run_dir} as run {stored['id']}: device {stored['device_serial']}, "
          f"{len(stored['steps'])} steps, {len(stored['calibrations'])} calibrations, "
          f"status {stored['status']}{' (' + stored['reason'] + ')' if stored['reason'] else ''}")
    return 0
