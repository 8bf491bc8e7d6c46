"""The controller's stored programs against the repository's: upload, read back, compare.

`upload_programs` types the variable declarations and enters every block (agent/programs);
`check_program` LISTs a program and the library it CALLs and raises ProgramMismatch naming the
first line that differs (or that the block is missing), so a run never starts a program that
is not the one this software was written for. docs/turntable-status.md, "Test programs".
"""
from __future__ import annotations

from pathlib import Path

from agent.devices.interfaces import DeviceError, TurntableController
from agent.devices.microlynx import MicroLynx
from agent.programs import (
    LIBRARY_FILE,
    LIBRARY_LABEL,
    PROGRAMS_DIR,
    VARIABLES_FILE,
    StoredProgram,
    listing,
    read_source,
    stored_program,
    upload_order,
)


class ProgramMismatch(DeviceError):
    """The program on the controller is missing or differs from the repository's."""


def _compare(name: str, expected: list[str], stored: list[str]) -> None:
    for number, (want, got) in enumerate(zip(expected, stored, strict=False), start=1):
        if want != got:
            raise ProgramMismatch(
                f"program {name} on the controller differs from the repository's at line "
                f"{number}: expected {want!r}, the controller has {got!r} (upload it: "
                f"wimucal programs --turntable PORT --upload)")
    if len(expected) != len(stored):
        raise ProgramMismatch(
            f"program {name} on the controller has {len(stored)} lines, the repository's "
            f"{len(expected)} (upload it: wimucal programs --turntable PORT --upload)")


def _stored_listing(driver: TurntableController, label: str) -> list[str]:
    try:
        return driver.listing(label)
    except DeviceError as exc:
        if "8001" in str(exc):
            raise ProgramMismatch(
                f"program {label} is not on the controller (upload it: wimucal programs "
                f"--turntable PORT --upload)") from exc
        raise


def check_program(driver: TurntableController, label: str,
                  directory: Path = PROGRAMS_DIR) -> StoredProgram:
    """The repository's program `label`, after checking it and the library are on the
    controller line for line; ProgramMismatch if not."""
    program = stored_program(label, directory)
    _compare(LIBRARY_LABEL, listing(read_source(LIBRARY_FILE, directory)),
             _stored_listing(driver, LIBRARY_LABEL))
    _compare(label, program.lines, _stored_listing(driver, label))
    return program


def upload_programs(driver: MicroLynx, directory: Path = PROGRAMS_DIR) -> list[str]:
    """Declare the variables, enter every block; return the blocks' labels, in order."""
    for line in listing(read_source(VARIABLES_FILE, directory)):
        driver.command(line)
    labels = []
    for name in upload_order(directory):
        lines = listing(read_source(name, directory))
        driver.upload(lines)
        labels.append(lines[0].split()[1])
    driver.command("SAVE")  # keep them through a power cycle
    return labels


def check_programs(driver: MicroLynx, directory: Path = PROGRAMS_DIR) -> dict[str, str | None]:
    """Every program's check: label -> None if it matches, else what is wrong."""
    results: dict[str, str | None] = {}
    for name in upload_order(directory):
        if name == LIBRARY_FILE:
            continue
        label = name.removesuffix(".mxt")
        try:
            check_program(driver, label, directory)
            results[label] = None
        except ProgramMismatch as exc:
            results[label] = str(exc)
    return results
