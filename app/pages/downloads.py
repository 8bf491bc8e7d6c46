"""A run's results as files: the same calibration.json, report.md and response.html that
`wimucal analyze` writes (app/analyze.py builds them), plus a CSV of the values.

A re-analysis adds one version to every channel at once, so "version N" of a run is one
consistent set; the newest is the default.
"""
from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.orm import Session

from app.analyze import calibration_document, report_markdown, response_html
from app.contracts.rundir import RunData
from app.models import Calibration
from app.pages.outcomes import judge_calibration
from app.services import NotFound, runs
from app.services.limits import load_limits

CSV_FIELDS = ("channel", "role", "unit", "version", "method", "threshold", "zero_offset_lsb",
              "zero_offset_stderr", "sensitivity", "sensitivity_stderr", "range_min",
              "range_max", "nonlinearity_pct_fs", "asymmetry_pct", "outcome", "qa_state")
# kind -> (file name suffix, media type)
KINDS = {"json": ("calibration.json", "application/json"),
         "csv": ("calibration.csv", "text/csv"),
         "report": ("report.md", "text/markdown"),
         "plot": ("response.html", "text/html")}


@dataclass(frozen=True)
class Download:
    filename: str
    media_type: str
    body: str


def _version_set(session: Session, run_id: int,
                 version: int | None) -> tuple[int, list[Calibration]]:
    run = runs.get_run(session, run_id)
    versions = sorted({c.version for c in run.calibrations})
    if not versions:
        raise NotFound(f"run {run_id} has no calibrations to download")
    chosen = versions[-1] if version is None else version
    calibrations = [c for c in run.calibrations if c.version == chosen]
    if not calibrations:
        raise NotFound(f"run {run_id} has no calibration version {chosen}; it has "
                       f"{', '.join(map(str, versions))}")
    return chosen, calibrations


def _csv(session: Session, calibrations: list[Calibration]) -> str:
    limit_set = load_limits(session)
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for c in calibrations:
        record = c.record.to_dict()
        row = {key: record.get(key) for key in CSV_FIELDS}
        row.update(version=c.version, method=c.method, threshold=c.threshold,
                   qa_state=c.qa_state, outcome=judge_calibration(c, limit_set).outcome)
        writer.writerow(row)
    return out.getvalue()


def download(session: Session, run_id: int, kind: str, version: int | None) -> Download:
    """Raises NotFound for an unknown run, version or kind."""
    if kind not in KINDS:
        raise NotFound(f"no download {kind!r}; expected one of {', '.join(KINDS)}")
    chosen, calibrations = _version_set(session, run_id, version)
    run = runs.get_run(session, run_id)
    suffix, media_type = KINDS[kind]
    filename = f"run{run_id}_v{chosen}_{suffix}"
    if kind == "csv":
        return Download(filename, media_type, _csv(session, calibrations))
    header = {**(run.header or {}), "device_serial": run.device.serial, "run_id": run.id}
    results = [c.result for c in calibrations]
    document = calibration_document(RunData(Path(f"run-{run_id}"), header, [], []), results,
                                    calibrations[0].method)
    if kind == "json":
        body = json.dumps(document, indent=2) + "\n"
    elif kind == "report":
        body = report_markdown(document, [])
    else:
        body = response_html(document)
    return Download(filename, media_type, body)
