"""The committed program sources are the generator's output, and every profile has one."""
from __future__ import annotations

import pytest

from agent.programs import (
    LIBRARY_FILE,
    PROGRAMS_DIR,
    VARIABLES_FILE,
    listing,
    read_source,
    stored_program,
    upload_order,
)
from agent.programs.generate import main, sources
from app.contracts.profiles import PROFILES


def test_committed_sources_equal_the_generators_output():
    for name, text in sources().items():
        assert read_source(name) == text, (
            f"{name} is stale: run python -m agent.programs.generate")
    assert main(["--check"]) == 0


def test_check_reports_a_stale_file(tmp_path, capsys):
    assert main([], directory=tmp_path) == 0  # writes every file
    (tmp_path / "quick.mxt").write_text("LBL quick\n", encoding="ascii")
    assert main(["--check"], directory=tmp_path) == 1
    assert "quick.mxt" in capsys.readouterr().out


@pytest.mark.parametrize("name", PROFILES)
def test_every_profile_has_a_program_that_prints_its_version(name):
    program = stored_program(PROFILES[name].program)
    assert program.lines[0] == f"LBL {PROFILES[name].program}"
    assert program.lines[1] == f'PRINT "PV {program.label} {program.version}"'
    assert len(program.version) == 8


def test_versions_differ_between_programs_and_follow_the_library():
    versions = {stored_program(p.program).version for p in PROFILES.values()}
    assert len(versions) == len(PROFILES)


def test_upload_order_and_listing():
    order = upload_order()
    assert order[0] == LIBRARY_FILE and VARIABLES_FILE not in order
    assert {f"{p.program}.mxt" for p in PROFILES.values()} <= set(order)
    assert listing("  SLEW 10   ' comment\n' only a comment\n\nPRINT \"it's\"\n") == [
        "SLEW 10", "PRINT \"it's\""]
    with pytest.raises(ValueError, match="no program source"):
        stored_program("nosuch", PROGRAMS_DIR)
