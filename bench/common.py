"""Helpers the benchmarks share: print a result table, write results to bench/results/."""
from __future__ import annotations

import json
import platform
from datetime import UTC, datetime
from pathlib import Path

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def print_table(rows: list[dict], columns: list[str]) -> None:
    """Rows as a fixed-width table on stdout; floats to 4 significant digits."""
    def cell(value) -> str:
        return f"{value:.4g}" if isinstance(value, float) else str(value)

    cells = [[cell(row[c]) for c in columns] for row in rows]
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(columns)]
    print("  ".join(c.rjust(w) for c, w in zip(columns, widths, strict=True)))
    for r in cells:
        print("  ".join(v.rjust(w) for v, w in zip(r, widths, strict=True)))


def write_results(name: str, results: dict) -> Path:
    """bench/results/<name>.json with the machine and time the numbers were taken on."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{name}.json"
    document = {"bench": name, "measured_at": datetime.now(UTC).isoformat(),
                "python": platform.python_version(), "machine": platform.machine(),
                **results}
    path.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return path
