"""The agents' websocket, `/agent/ws` (docs/agent-protocol.md); the hub does the work."""
from __future__ import annotations

from fastapi import APIRouter, WebSocket

from app.deps import HubDep

router = APIRouter()


@router.websocket("/agent/ws")
async def serve_agent(websocket: WebSocket, hub: HubDep) -> None:
    await hub.serve_agent(websocket)
