"""The controller's stored programs as the lab uploads them: MicroLYNX source files.

`variables.mxt` declares the user variables (typed as immediate `VAR` commands), `wimulib.mxt`
is the library block (status lines, step loops, the program clock) and `<program>.mxt` is one
test program per profile. All of them are generated from the profiles' step tables by
`python -m agent.programs.generate` (tests/agent/test_programs.py checks they are current).

What the controller keeps is each line without its comment and indent; `listing(text)` is that
form, which `LIST` prints back and the agent compares. Each program prints its version first,
`PV <program> <version>`: the first 8 hex digits of the SHA-256 of the library's and the
program's listing (docs/turntable-status.md).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

PROGRAMS_DIR = Path(__file__).parent
VARIABLES_FILE = "variables.mxt"
LIBRARY_FILE = "wimulib.mxt"
LIBRARY_LABEL = "WIMULIB"
_VERSION_LINE = re.compile(r'^PRINT "PV (\S+) ([0-9a-f]{8})"$')


def strip_comment(line: str) -> str:
    """The line without its `'` comment (a quote inside a string is text) and outer blanks."""
    inside = False
    for index, char in enumerate(line):
        if char == '"':
            inside = not inside
        elif char == "'" and not inside:
            return line[:index].strip()
    return line.strip()


def listing(text: str) -> list[str]:
    """A source file's lines as the controller stores and LISTs them."""
    return [kept for line in text.splitlines() if (kept := strip_comment(line))]


@dataclass(frozen=True)
class StoredProgram:
    label: str           # the program's LBL, started with EXEC
    lines: list[str]     # its listing
    version: str         # what its PV line prints


def read_source(file_name: str, directory: Path = PROGRAMS_DIR) -> str:
    return (directory / file_name).read_text(encoding="ascii")


def stored_program(label: str, directory: Path = PROGRAMS_DIR) -> StoredProgram:
    """The repository's program `label`; ValueError if there is no such file or PV line."""
    path = directory / f"{label}.mxt"
    if not path.is_file():
        raise ValueError(f"no program source {path} for program {label!r}")
    lines = listing(path.read_text(encoding="ascii"))
    for line in lines:
        match = _VERSION_LINE.match(line)
        if match and match.group(1) == label:
            return StoredProgram(label, lines, match.group(2))
    raise ValueError(f"{path} has no line PRINT \"PV {label} <8 hex digits>\"")


def upload_order(directory: Path = PROGRAMS_DIR) -> list[str]:
    """The program files in the order they are uploaded: the library, then the programs."""
    programs = sorted(p.name for p in directory.glob("*.mxt")
                      if p.name not in (VARIABLES_FILE, LIBRARY_FILE))
    return [LIBRARY_FILE, *programs]
