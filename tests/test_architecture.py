"""The import rules of pyproject.toml's [tool.importlinter] hold, and each one can fail.

`make lint` runs lint-imports on the tree. Here each rule is shown to bite: a copy of the
packages with one forbidden import added must break exactly that contract.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"


def _lint_imports(tree: Path) -> subprocess.CompletedProcess[str]:
    # The copy's packages come first on the path: lint-imports analyses what it imports.
    return subprocess.run([str(LINT_IMPORTS), "--no-cache", str(ROOT / "pyproject.toml")],
                          cwd=tree, capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"})


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    copy = tmp_path_factory.mktemp("tree")
    for package in ("app", "agent"):
        shutil.copytree(ROOT / package, copy / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    return copy


def test_the_tree_keeps_every_contract(tree):
    result = _lint_imports(tree)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


@pytest.mark.parametrize("module, forbidden, contracts", [
    ("app/calibration/fit.py", "import fastapi", {"engine"}),
    ("app/calibration/fit.py", "import app.services", {"engine"}),
    ("app/services/runs.py", "import agent.devices.microlynx", {"server"}),
    ("app/pages/charts.py", "import agent.sim.wimu", {"server", "simulator"}),
    ("agent/capture.py", "import agent.sim.turntable", {"simulator"}),
    ("agent/link.py", "import app.models", {"agent"}),
    ("app/contracts/rundir.py", "import serial", {"contracts"}),
])
def test_a_forbidden_import_breaks_its_contract(tree, module, forbidden, contracts):
    path = tree / module
    original = path.read_text()
    try:
        path.write_text(original + f"\n{forbidden}  # the forbidden import under test\n")
        result = _lint_imports(tree)
    finally:
        path.write_text(original)
    assert result.returncode == 1, result.stdout + result.stderr
    broken = {line.split(":")[0] for line in result.stdout.splitlines()
              if line.endswith("BROKEN")}
    assert broken == contracts, result.stdout
