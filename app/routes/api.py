"""The REST API under /api/v1: only includes the routers (one module per resource)."""
from __future__ import annotations

from fastapi import APIRouter

from app.routes import (
    admin,
    api_calibrations,
    api_catalog,
    api_devices,
    api_export,
    api_imports,
    api_quality,
    api_runs,
    api_unit_calibrations,
    auth,
)
from app.routes.api_errors import MAX_BODY_BYTES, REFUSED_BODY_RESPONSES, Responses
from app.schemas import Message

# Every route needs a login or a token (app/deps.py); say so once for all of them.
AUTH_RESPONSES: Responses = {
    401: {"model": Message, "description": "Not logged in, or an unknown or revoked token; "
          "WWW-Authenticate names the schemes."},
    403: {"model": Message, "description": "Logged in, but the role, the token's scope or "
          "the CSRF token is wrong; the message says which."},
    **REFUSED_BODY_RESPONSES}

api_router = APIRouter(prefix="/api/v1", max_body_size=MAX_BODY_BYTES)
for module in (api_devices, api_runs, api_calibrations, api_unit_calibrations, api_export,
               api_catalog, api_imports, api_quality, admin):
    api_router.include_router(module.router, responses=AUTH_RESPONSES)
api_router.include_router(auth.me_router, responses=AUTH_RESPONSES)
