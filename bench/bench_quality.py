"""The quality system's costs: printing a certificate to PDF with Chromium, the units-due
list (one in-force query per calibrated unit) and yield/Cpk over a period, on bench_api's
store (N units x M runs, gyro_z_440 approved on each).

Run: .venv/bin/python -m bench quality [--units N] [--runs-per-unit M] [--prints P]
     -> table on stdout, JSON in bench/results/quality.json. Medians of repeated timings.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

from app.db import make_engine, make_session_factory, upgrade_database
from app.pages import pdf
from app.pages.templating import environment
from app.services import capability, certificates, equipment, intervals
from bench.bench_api import T0, build
from bench.common import print_table, write_results

CHROMIUM = Path("/usr/bin/chromium")
REPEATS = 5


def _median_s(action, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        action()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _certificate_html() -> str:
    """A realistic certificate document: the template over a filled Certificate."""
    value = certificates.Value("Sensitivity", 3.71956, 0.00062, "lsb/(deg/s)")
    channel = certificates.ChannelValues("gyro_z_440", "deg/s", 1, 1, [value] * 8)
    certificate = certificates.Certificate(
        number="WC-000001", title="Calibration certificate · channel gyro_z_440",
        serial="WIMU-00001", model="WIMU-T1", run_id=1, measured_at=datetime.now(UTC),
        station="bench", operator="ann",
        procedure=certificates.Procedure("quick", "demo", "rate", "quick", "0" * 16, 8, "+z",
                                         None, "robust", "wimucal-cal/1", "0.1.0"),
        environment=certificates.Environment(24.1, 23.9, 24.4),
        references=[certificates.Reference("turntable", "NSC-1S", "NSC-1", "Lab",
                                           "2026-01-01", "2027-01-01", True, None, None)],
        channels=[channel], approval=certificates.Approval("quinn", datetime.now(UTC), None))
    return environment.get_template("certificate_channel.html").render(
        request=None, certificate=certificate, print=True,
        stylesheet=(Path(__file__).resolve().parents[1] / "static/css/certificate.css")
        .as_uri(), pdf_url="")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--units", type=int, default=2000)
    parser.add_argument("--runs-per-unit", type=int, default=5)
    parser.add_argument("--prints", type=int, default=REPEATS)
    args = parser.parse_args(sys.argv[1:])
    rows = []
    if CHROMIUM.exists():
        html = _certificate_html()
        rows.append({"what": "certificate PDF (Chromium print)", "size": 1,
                     "median_s": _median_s(lambda: pdf.html_to_pdf(html, CHROMIUM),
                                           args.prints)})
    with tempfile.TemporaryDirectory() as work:
        url = f"sqlite:///{work}/bench.db"
        upgrade_database(url)
        engine = make_engine(url)
        build(engine, args.units, args.runs_per_unit)
        factory = make_session_factory(engine)
        today = equipment.today()
        start, end = T0.date(), today
        with factory() as session:
            rows.append({"what": "units due (all calibrated units)", "size": args.units,
                         "median_s": _median_s(lambda: intervals.units_due(session, today, None),
                                               3)})
            calibrations_n = args.units * args.runs_per_unit * 2
            rows.append({"what": "yield and Cpk over the period", "size": calibrations_n,
                         "median_s": _median_s(lambda: capability.capability(session, start,
                                                                             end), 3)})
        engine.dispose()
    print_table(rows, ["what", "size", "median_s"])
    path = write_results("quality", {"units": args.units, "runs_per_unit": args.runs_per_unit,
                                     "results": rows})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
