"""The agents' websocket, `/agent/ws` (docs/agent-protocol.md); the hub does the work.

The protocol's JSON Schemas are public, like /openapi.json: whoever writes an agent needs them
before holding a station token, and they hold nothing a token guards.
"""
from __future__ import annotations

from fastapi import APIRouter, HTTPException, WebSocket
from fastapi.responses import JSONResponse

from app.contracts import schemas
from app.contracts.protocol import PROTOCOL_VERSION
from app.deps import HubDep

router = APIRouter()


@router.websocket("/agent/ws")
async def serve_agent(websocket: WebSocket, hub: HubDep) -> None:
    await hub.serve_agent(websocket)


@router.get("/agent/schemas", include_in_schema=False)
def list_schemas() -> dict:
    return {"protocol_version": PROTOCOL_VERSION,
            "schemas": {name: f"/agent/schemas/{name}.json" for name in schemas.MODELS}}


@router.get("/agent/schemas/{name}.json", include_in_schema=False)
def get_schema(name: str) -> JSONResponse:
    if name not in schemas.MODELS:
        raise HTTPException(404, f"no schema {name!r}; expected one of "
                                 f"{', '.join(schemas.MODELS)}")
    return JSONResponse(schemas.schema(name))
