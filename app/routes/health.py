"""Health probes for a supervisor or load balancer, unauthenticated and cheap.

- `/healthz`: the process is alive and answering (no database touched).
- `/readyz`: it can serve: the database is reachable and at this code's schema revision;
  503 with the reason otherwise, so a balancer sends no traffic to it meanwhile.
Neither says more than "ok" or the reason: nothing a stranger could use.
"""
from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from app.db import readiness_problem

router = APIRouter(include_in_schema=False)


@router.get("/healthz")
async def alive() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz")
def ready(request: Request) -> JSONResponse:
    # A sync route: the query runs in a worker thread, never on the event loop.
    problem = readiness_problem(request.app.state.engine, request.app.state.schema_head)
    if problem is not None:
        return JSONResponse({"status": "not ready", "reason": problem}, status_code=503)
    return JSONResponse({"status": "ok"})
