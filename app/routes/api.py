"""The REST API under /api/v1: only includes the routers (one module per resource)."""
from __future__ import annotations

from fastapi import APIRouter

from app.routes import api_calibrations, api_catalog, api_devices, api_export, api_runs

api_router = APIRouter(prefix="/api/v1")
for module in (api_devices, api_runs, api_calibrations, api_export, api_catalog):
    api_router.include_router(module.router)
