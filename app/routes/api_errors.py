"""Refused API requests all answer one body, `{"detail": "<what was wrong, what was
expected>"}` (schemas.Message): FastAPI's own validation errors are folded into that text,
and its terse 400 says what was expected, so a client reads every refusal the same way.
Pages keep FastAPI's defaults."""
from __future__ import annotations

from typing import Any

from fastapi import Request
from fastapi.exception_handlers import http_exception_handler, request_validation_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException

from app.schemas import Message

ERRORS_SHOWN = 3
VALUE_CHARS_SHOWN = 60
# A JSON body of the API is a few hundred bytes; the import's archive has its own limit.
MAX_BODY_BYTES = 1024 * 1024

# FastAPI's `responses=` of a route: status -> OpenAPI response (model, description, ...).
Responses = dict[int | str, dict[str, Any]]

REFUSED_BODY_RESPONSES: Responses = {
    400: {"model": Message, "description": "The body cannot be parsed (not UTF-8 JSON, or "
          "a broken multipart form)."},
    413: {"description": "The body is larger than the route accepts (1 MiB; an import's "
          "archive: docs/import.md). Plain text: the server stops reading before any route."},
    422: {"model": Message, "description": "A parameter or the body is malformed; the "
          "message names it and says what was expected."}}
# FastAPI's own words for this, and what we say instead.
REWORDED = {
    (400, "There was an error parsing the body"):
        "the body cannot be parsed: expected UTF-8 JSON (Content-Type: application/json), "
        "or a multipart form where the route takes a file",
}


def describe(exc: RequestValidationError) -> str:
    """'query.limit: Input should be greater than or equal to 1 (got '0'); ...'."""
    parts = []
    for error in exc.errors()[:ERRORS_SHOWN]:
        where = ".".join(str(p) for p in error.get("loc", ())) or "request"
        given = error.get("input")
        shown = "" if isinstance(given, (dict, list)) or given is None else \
            f" (got {str(given)[:VALUE_CHARS_SHOWN]!r})"
        parts.append(f"{where}: {error.get('msg', 'invalid')}{shown}")
    more = len(exc.errors()) - ERRORS_SHOWN
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


async def http_error(request: Request, exc: HTTPException) -> Response:
    reworded = REWORDED.get((exc.status_code, exc.detail))
    if reworded is None or not request.url.path.startswith("/api/"):
        return await http_exception_handler(request, exc)
    return JSONResponse(status_code=exc.status_code, content={"detail": reworded})


async def validation_error(request: Request, exc: RequestValidationError) -> Response:
    if not request.url.path.startswith("/api/"):
        return await request_validation_exception_handler(request, exc)
    return JSONResponse(status_code=422, content={"detail": describe(exc)})
