"""HTML to PDF with Chromium's print-to-PDF (Debian's chromium package, headless).

The certificate page's own HTML is printed, so the PDF is what the browser shows (the same
engine lays it out; static/css/certificate.css has the print rules). Each print is a fresh
Chromium process with its own throw-away profile in a temporary directory, which is removed
afterwards. The HTML it is given carries a Content-Security-Policy allowing nothing but the
local stylesheet: no script runs and nothing is fetched from anywhere.

Failure modes: Chromium missing -> PdfUnavailable (503) naming the setting; Chromium failing
or writing no file -> PdfUnavailable with its exit status and the tail of its output. A
generous deadline (PRINT_DEADLINE_S) is only a last guard against a hung browser.
"""
from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

from app.services import ServiceError

PRINT_DEADLINE_S = 120.0
CHROMIUM_ARGS = ("--headless", "--disable-gpu", "--no-pdf-header-footer", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--disable-extensions", "--disable-quic")


class PdfUnavailable(ServiceError):
    status = 503


def html_to_pdf(html: str, chromium: Path) -> bytes:
    if not chromium.exists():
        raise PdfUnavailable(f"PDF certificates need Chromium at {chromium} (Debian's chromium "
                             "package, or set WIMUCAL_CHROMIUM_PATH); the HTML certificate is "
                             "available meanwhile")
    with tempfile.TemporaryDirectory(prefix="wimucal-pdf-") as work:
        page, pdf = Path(work) / "certificate.html", Path(work) / "certificate.pdf"
        page.write_text(html, encoding="utf-8")
        # Chromium refuses to run as root inside its sandbox (a container's usual user).
        sandbox = ("--no-sandbox",) if os.geteuid() == 0 else ()
        try:
            done = subprocess.run(
                [str(chromium), *CHROMIUM_ARGS, *sandbox, f"--user-data-dir={work}/profile",
                 f"--print-to-pdf={pdf}", page.as_uri()],
                capture_output=True, text=True, timeout=PRINT_DEADLINE_S, check=False)
        except subprocess.TimeoutExpired:
            raise PdfUnavailable(f"Chromium did not print the certificate within "
                                 f"{PRINT_DEADLINE_S:.0f} s") from None
        if done.returncode != 0 or not pdf.exists() or pdf.stat().st_size == 0:
            raise PdfUnavailable(f"Chromium could not print the certificate (exit "
                                 f"{done.returncode}): {done.stderr[-500:].strip()}")
        return pdf.read_bytes()
