"""Builds the FastAPI app from Settings: database (migrated), station hub, routers, errors.

Routers: the health probes (/healthz, /readyz), the metrics (/metrics), the REST API
(/api/v1), the agents' websocket (/agent/ws), login and logout, the browser pages (/). A 401 on
a page becomes a redirect to the login form.
"""
from __future__ import annotations

from collections.abc import Awaitable, Callable
from contextlib import asynccontextmanager
from typing import TypeVar

import anyio.to_thread
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException

from app.auth.access import NotAuthenticated
from app.auth.login_redirect import redirect_to_login
from app.db import make_engine, make_session_factory, prepare_database, schema_revisions
from app.pages.shared_renders import SharedRenders
from app.routes import agent_ws, api_errors, auth, health, metrics, pages
from app.routes.api import api_router
from app.security_headers import SecurityHeaders
from app.services import ServiceError, engine_pool, profiles, stations
from app.services.metrics import ServerMetrics
from app.services.station_hub import StationHub
from app.settings import Settings

E = TypeVar("E", bound=Exception)

OPENAPI_TAGS = [
    {"name": "devices", "description": "WIMUs by serial number, their history and current "
     "approved conversion values."},
    {"name": "runs", "description": "Runs on a station: start, abort, status, steps, raw "
     "samples."},
    {"name": "calibrations", "description": "Immutable, versioned calibrations and QA review."},
    {"name": "export", "description": "The production database's pull, with a cursor."},
    {"name": "profiles", "description": "Test profiles (stored turntable programs)."},
    {"name": "stations", "description": "Turntable stations and whether they are online."},
    {"name": "auth", "description": "The logged-in user and the session's CSRF token "
     "(docs/security.md)."},
    {"name": "quality", "description": "Certificates, the reference-equipment register, "
     "units due for recalibration, yield and Cpk."},
    {"name": "admin", "description": "Users and read-only API tokens (admins)."},
    {"name": "audit", "description": "Who started, aborted, re-analysed, reviewed and "
     "exported what, and when (admins)."},
]


async def _service_error(_request: Request, exc: ServiceError) -> JSONResponse:
    return JSONResponse(status_code=exc.status, content={"detail": exc.message})


def _handle(app: FastAPI, exc_type: type[E],
            handler: Callable[[Request, E], Awaitable[Response]]) -> None:
    """Register `handler` for `exc_type`; Starlette types every handler as taking any
    Exception, and calls this one only for exc_type."""
    async def call(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, exc_type)
        return await handler(request, exc)
    app.add_exception_handler(exc_type, call)


def create_app(settings: Settings | None = None, *, replicate: bool = False) -> FastAPI:
    """The app; raises app.db.DatabaseNotReady when the database cannot be used.

    `replicate` (what `wimucal serve` asks for): on PostgreSQL, join the other server
    replicas (app/services/replication.py) while the app runs. In-process test clients,
    which may run one app's lifespan on several event loops, leave it off."""
    settings = settings or Settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    engine = make_engine(settings.database_url)
    prepare_database(engine, settings.database_url, migrate=settings.migrate_on_start)
    session_factory = make_session_factory(engine)
    with session_factory() as session:
        profiles.sync_profiles(session)
        for name, token in settings.station_tokens.items():
            stations.provision(session, name, token)
        session.commit()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        engine_pool.start(settings.engine_workers)
        await app.state.hub.start()  # on PostgreSQL: joins the other replicas
        yield
        await app.state.hub.stop()
        await anyio.to_thread.run_sync(engine_pool.stop)
        engine.dispose()

    app = FastAPI(title="wimucal", version="1", openapi_tags=OPENAPI_TAGS, lifespan=lifespan,
                  description="Turntable calibration of wireless IMUs: runs, calibrations, "
                  "QA review and the production export.")
    app.state.settings = settings
    app.state.engine = engine
    app.state.session_factory = session_factory
    app.state.schema_head = schema_revisions(engine)[1]
    app.state.metrics = ServerMetrics()
    app.state.hub = StationHub(session_factory, metrics=app.state.metrics,
                               replicas_url=settings.database_url if replicate else "")
    app.state.shared_renders = SharedRenders()
    _handle(app, ServiceError, _service_error)
    _handle(app, RequestValidationError, api_errors.validation_error)
    _handle(app, HTTPException, api_errors.http_error)
    _handle(app, NotAuthenticated, redirect_to_login)
    app.add_middleware(SecurityHeaders, tls=settings.serves_tls)
    app.include_router(health.router)
    app.include_router(metrics.router)
    app.include_router(api_router)
    app.include_router(agent_ws.router)
    app.include_router(auth.router)
    app.include_router(pages.router)
    return app
