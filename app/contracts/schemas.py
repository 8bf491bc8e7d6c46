"""JSON Schemas of every wire message and of the run.json header, generated from the models.

The server publishes them (GET /agent/schemas, /agent/schemas/NAME.json) and docs/schemas/
keeps a copy for whoever implements the protocol without a server at hand; a test checks that
the copy matches. Regenerate it with `python -m app.contracts.schemas docs/schemas`.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from app.contracts import protocol
from app.contracts.header import RunHeader

MODELS: dict[str, type[BaseModel]] = {
    # agent -> server
    "hello": protocol.Hello,
    "status": protocol.Status,
    "run_started": protocol.RunStarted,
    "step": protocol.StepMessage,
    "run_finished": protocol.RunFinished,
    "agent_error": protocol.AgentError,
    # server -> agent
    "welcome": protocol.Welcome,
    "start": protocol.Start,
    "abort": protocol.Abort,
    "ack": protocol.Ack,
    "server_error": protocol.ServerError,
    # the header inside run_started and run_finished
    "run_header": RunHeader,
}


def schema(name: str) -> dict[str, Any]:
    """The JSON Schema of one message (KeyError for an unknown name)."""
    return MODELS[name].model_json_schema()


def schema_text(name: str) -> str:
    """The schema as the file in docs/schemas holds it."""
    return json.dumps(schema(name), indent=2, sort_keys=True) + "\n"


def write_all(directory: Path) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in MODELS:
        path = directory / f"{name}.json"
        path.write_text(schema_text(name), encoding="utf-8")
        paths.append(path)
    return paths


if __name__ == "__main__":
    for written in write_all(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/schemas")):
        print(written)
