"""The Jinja2 environment (autoescape on) and `render`, which serves a page or its fragment.

One URL serves both: a plain request gets the page, an htmx request (HX-Request header) gets
only the fragment the page includes, so there is one template per piece of HTML.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from fastapi import Request, Response
from fastapi.responses import RedirectResponse
from fastapi.templating import Jinja2Templates
from jinja2 import Environment, FileSystemLoader, StrictUndefined

from app.auth.access import holds_role
from app.pages import format as fmt
from app.services.certificates import channel_number

TEMPLATES_DIR = Path(__file__).resolve().parents[2] / "templates"
STATIC_DIR = Path(__file__).resolve().parents[2] / "static"

# StrictUndefined: a misspelt variable fails the test that renders it instead of printing "".
# auto_reload off: templates change only with a new release, and checking every template's
# file on each render was a tenth of the server's time under load (bench load, py-spy).
environment = Environment(loader=FileSystemLoader(TEMPLATES_DIR), autoescape=True,
                          undefined=StrictUndefined, trim_blocks=True, lstrip_blocks=True,
                          auto_reload=False)
environment.filters.update(num=fmt.num, pm=fmt.plus_minus, sig=fmt.significant,
                           when=fmt.when, duration=fmt.duration)
environment.globals.update(holds_role=holds_role, certificate_number=channel_number)
templates = Jinja2Templates(env=environment)


def is_htmx(request: Request) -> bool:
    # A boosted link wants the whole page; only a targeted htmx request wants a fragment.
    return (request.headers.get("HX-Request") == "true"
            and request.headers.get("HX-Boosted") != "true")


def render(request: Request, page: str, context: dict[str, Any], *,
           fragment: str | None = None, status_code: int = 200, headers=None):
    """The page, or `fragment` for an htmx request (when the page has one)."""
    name = fragment if fragment and is_htmx(request) else page
    return templates.TemplateResponse(request, name, {**_who(request), **context},
                                      status_code=status_code, headers=headers)


def render_fragment(name: str, request: Request, **context: Any) -> str:
    """A fragment as a string, for the live stream (not a response of its own)."""
    return environment.get_template(name).render(request=request, **_who(request), **context)


def _who(request: Request) -> dict[str, Any]:
    """`current_user` and `csrf_token` for every template, set by the auth dependency; the
    login page (no session yet) gets None and ""."""
    return {"current_user": getattr(request.state, "user", None),
            "csrf_token": getattr(request.state, "csrf_token", "")}


def local_path(url: str) -> str:
    """Only a path on this site may be a redirect target (no open redirect)."""
    parts = urlsplit(url)
    safe = not parts.scheme and not parts.netloc and url.startswith("/") and \
        not url.startswith("//")
    return url if safe else "/"


def see_other(request: Request, url: str) -> Response:
    """After a form post: a 303 for a plain form; HX-Redirect so htmx loads the whole page."""
    if is_htmx(request):
        return Response(status_code=200, headers={"HX-Redirect": url})
    return RedirectResponse(url, 303)
