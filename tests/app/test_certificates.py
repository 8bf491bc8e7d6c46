"""Certificates: only for an approved calibration, a stable number, every value with its
expanded uncertainty (k = 2), procedure, environment, reference equipment and approval; the
PDF is that page printed by the real Chromium, read back with pdftotext."""
from __future__ import annotations

import re
import subprocess
from datetime import timedelta
from pathlib import Path

import pytest

from app.pages import pdf
from app.services import calibrations, certificates, equipment, stations
from tests.processes import system_tool as tool

SERIAL = "WIMU-C1"


def pdf_text(body: bytes, tmp_path: Path) -> str:
    path = tmp_path / "certificate.pdf"
    path.write_bytes(body)
    # Reading order, whitespace folded: a table cell wrapped onto two lines reads as one.
    return " ".join(subprocess.run([tool("pdftotext"), str(path), "-"], check=True,
                                   capture_output=True, text=True).stdout.split())


@pytest.fixture
def approved(session_factory, completed_run, station_name):
    """The approved gyro_z_440 calibration of a run made with an in-date turntable."""
    with session_factory() as session:
        table = equipment.register(session, station_name, "turntable", "NSC-1S #4411", "quinn")
        equipment.record_calibration(
            session, table.id, certificate_number="NSC-2026-0042", calibrated_by="Tyndall Lab",
            calibrated_on=equipment.today() - timedelta(days=20), interval_days=365,
            actor="quinn")
        session.commit()
    run_id = completed_run(SERIAL)
    with session_factory() as session:
        calibration = next(c for c in calibrations.list_for_run(session, run_id)
                           if c.channel == "gyro_z_440")
        calibrations.review(session, calibration.id, "approved", "quinn", "fit clean")
        session.commit()
        return calibration


def test_only_an_approved_calibration_has_a_certificate(client_as, session_factory,
                                                       completed_run):
    run_id = completed_run("WIMU-C2")
    with session_factory() as session:
        pending = calibrations.list_for_run(session, run_id)[0]
    client = client_as("operator")
    page = client.get(f"/calibrations/{pending.id}/certificate")
    assert page.status_code == 409 and "only for an approved calibration" in page.text
    assert client.get(f"/api/v1/calibrations/{pending.id}/certificate").status_code == 409
    assert client.get("/api/v1/calibrations/999999/certificate").status_code == 404


def test_the_certificate_page_says_everything(client_as, approved, session_factory):
    html = client_as("operator").get(f"/calibrations/{approved.id}/certificate").text
    number = certificates.channel_number(approved.id)
    assert number == f"WC-{approved.id:06d}" and f'data-certificate-number="{number}"' in html
    for text in (SERIAL, "WIMU-T1", "quick", "test-1", "NSC-2026-0042", "Tyndall Lab",
                 "quinn", "fit clean", "k = 2", "°C mean"):
        assert text in html, text
    u = approved.record.budget("sensitivity").expanded  # the GUM budget's, k = 2
    assert u > 2 * approved.sensitivity_stderr          # Type B terms are in it
    figures = re.search(r'data-label="Sensitivity">.*?<td class="num">([\d.]+) ± ([\d.]+)',
                        html, re.S)
    assert abs(float(figures.group(1)) - approved.sensitivity) <= u / 10
    assert float(figures.group(2)) == pytest.approx(u, rel=0.05)  # two significant figures
    assert "<script" not in html


def test_the_pdf_is_the_page_printed_by_chromium(client_as, approved, tmp_path, settings):
    tool(str(settings.chromium_path))
    response = client_as("qa").get(f"/api/v1/calibrations/{approved.id}/certificate")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/pdf"
    number = certificates.channel_number(approved.id)
    assert f'filename="{number}_{SERIAL}.pdf"' in response.headers["content-disposition"]
    text = pdf_text(response.content, tmp_path)
    for expected in (number, SERIAL, "NSC-2026-0042", "Tyndall Lab", "quinn", "k = 2"):
        assert expected in text, expected
    sensitivity = re.search(r"Sensitivity\s+([\d.]+) ± ([\d.]+) lsb/\(deg/s\)", text)
    u = approved.record.budget("sensitivity").expanded
    assert abs(float(sensitivity.group(1)) - approved.sensitivity) <= u / 10
    assert float(sensitivity.group(2)) == pytest.approx(u, rel=0.05)
    assert "Download PDF" not in text  # the toolbar is the page's, not the document's


def test_a_server_without_chromium_says_so(approved, settings, tmp_path):
    with pytest.raises(pdf.PdfUnavailable, match="WIMUCAL_CHROMIUM_PATH"):
        pdf.html_to_pdf("<p>x</p>", tmp_path / "no-chromium")


def test_a_station_outside_the_register_is_stated_on_the_certificate(
        client_as, session_factory, completed_run):
    with session_factory() as session:
        stations.create_station(session, "other")  # irrelevant: the run's station matters
        session.commit()
    run_id = completed_run("WIMU-C3")
    with session_factory() as session:
        calibration = calibrations.list_for_run(session, run_id)[0]
        calibrations.review(session, calibration.id, "approved", "quinn", None)
        session.commit()
    html = client_as("qa").get(f"/calibrations/{calibration.id}/certificate").text
    assert "not traceable to a calibrated turntable" in html
