"""The agents' websocket declines per-message deflate (app/serve_cli.py): inflating ~40 kB
steps on the event loop cost the server 8-15 % of its ingest rate (bench ingest)."""
from __future__ import annotations

from websockets.sync.client import connect


def test_the_agent_websocket_declines_per_message_deflate(server):
    url = server.url.replace("http", "ws", 1) + "/agent/ws"
    with connect(url, compression="deflate") as ws:  # offered, as the agent's client does
        assert ws.request.headers.get("Sec-WebSocket-Extensions", "").startswith(
            "permessage-deflate")
        assert "Sec-WebSocket-Extensions" not in ws.response.headers
