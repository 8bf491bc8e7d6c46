"""401 on a page: send the browser to the login form, then back (API clients keep the 401)."""
from __future__ import annotations

from urllib.parse import quote

from fastapi import Request, Response
from fastapi.exception_handlers import http_exception_handler
from fastapi.responses import RedirectResponse

from app.auth.access import NotAuthenticated


def wants_page(request: Request) -> bool:
    return not request.url.path.startswith("/api/") and (
        request.headers.get("HX-Request") == "true"
        or "text/html" in request.headers.get("accept", ""))


async def redirect_to_login(request: Request, exc: NotAuthenticated) -> Response:
    if not wants_page(request):
        return await http_exception_handler(request, exc)
    here = request.url.path + (f"?{request.url.query}" if request.url.query else "")
    target = f"/login?next={quote(here, safe='')}"
    if request.headers.get("HX-Request") == "true":  # htmx follows this with a full page load
        return Response(status_code=200, headers={"HX-Redirect": target})
    return RedirectResponse(target, status_code=303)
