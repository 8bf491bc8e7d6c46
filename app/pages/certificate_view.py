"""A certificate as HTML (the page) and as PDF (that HTML printed by Chromium).

Both come from one template (`certificate_channel.html` over templates/_partials/certificate/);
they differ only in the stylesheet's address (the site's for the page, the file on disk for
the printer, which fetches nothing else) and in the page's toolbar.
"""
from __future__ import annotations

from fastapi import Request
from sqlalchemy.orm import Session

from app.pages import pdf
from app.pages.templating import STATIC_DIR, environment
from app.services import certificates

STYLESHEET = STATIC_DIR / "css" / "certificate.css"


def certificate_html(request: Request, certificate: certificates.Certificate, *,
                     print_version: bool, pdf_url: str = "") -> str:
    stylesheet = STYLESHEET.as_uri() if print_version else \
        str(request.url_for("static", path="css/certificate.css").path)
    return environment.get_template("certificate_channel.html").render(
        request=request, certificate=certificate, print=print_version,
        stylesheet=stylesheet, pdf_url=pdf_url)


def channel_certificate_pdf(request: Request, session: Session, calibration_id: int,
                            ) -> tuple[str, bytes]:
    """(file name, PDF bytes); NotFound, Conflict (not approved), PdfUnavailable."""
    certificate = certificates.channel_certificate(session, calibration_id)
    html = certificate_html(request, certificate, print_version=True)
    body = pdf.html_to_pdf(html, request.app.state.settings.chromium_path)
    return f"{certificate.number}_{certificate.serial}.pdf", body
