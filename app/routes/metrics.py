"""GET /metrics: the Prometheus exposition (app/services/metrics.py), for admins or a scraper.

A scraper sends `Authorization: Bearer <WIMUCAL_METRICS_TOKEN>`; without that setting, or
with another credential, only a logged-in admin may read it.
"""
from __future__ import annotations

import secrets

from fastapi import APIRouter, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST

from app.auth import access
from app.deps import CookieDep, SessionDep, SettingsDep

router = APIRouter(include_in_schema=False)


@router.get("/metrics")
async def read_metrics(request: Request, session: SessionDep, settings: SettingsDep,
                       cookie: CookieDep) -> Response:
    scheme, _, credentials = request.headers.get("authorization", "").partition(" ")
    token = settings.metrics_token
    if not (token and scheme.lower() == "bearer"
            and secrets.compare_digest(credentials.strip().encode(), token.encode())):
        access.check_role(await access.session_user(request, session, settings, cookie),
                          "admin")
    return Response(request.app.state.metrics.exposition(), media_type=CONTENT_TYPE_LATEST)
