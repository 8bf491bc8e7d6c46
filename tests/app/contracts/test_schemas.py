"""The published JSON Schemas: docs/schemas matches the models, the server serves them, and
every refusal code is documented."""
from __future__ import annotations

import json
import typing
from pathlib import Path

import pytest

from app.contracts import schemas
from app.contracts.channels import KIND_UNITS
from app.contracts.header import HeaderError, parse_header
from app.contracts.protocol import ERROR_CODES, ErrorCode

DOCS = Path(__file__).resolve().parents[3] / "docs"


@pytest.mark.parametrize("name", list(schemas.MODELS))
def test_the_copy_in_docs_matches_the_model(name):
    path = DOCS / "schemas" / f"{name}.json"
    assert path.read_text(encoding="utf-8") == schemas.schema_text(name), (
        f"{path} is stale: run `python -m app.contracts.schemas docs/schemas`")


def test_docs_hold_no_schema_of_a_model_that_is_gone():
    assert sorted(p.stem for p in (DOCS / "schemas").glob("*.json")) == sorted(schemas.MODELS)


def test_every_error_code_is_typed_and_documented():
    assert set(typing.get_args(ErrorCode)) == set(ERROR_CODES)
    protocol_doc = (DOCS / "agent-protocol.md").read_text(encoding="utf-8")
    for code, retryable in ERROR_CODES.items():
        assert f"| `{code}` | {'yes' if retryable else 'no'} |" in protocol_doc, code


def test_the_header_schema_refuses_text_for_a_number_and_an_unknown_kind():
    with pytest.raises(HeaderError, match="sample_rate_hz"):
        parse_header({"format": "wimucal-run/1", "device_serial": "A", "stimulus": "rate",
                      "sample_rate_hz": "200", "orientation": "+z", "aligned_axis": "z",
                      "aligned_sign": 1,
                      "channels": [{"name": "g", "kind": "gyroscope", "unit": "deg/s"}]})
    with pytest.raises(HeaderError, match="channels.0.kind"):
        parse_header({"format": "wimucal-run/1", "device_serial": "A", "stimulus": "rate",
                      "sample_rate_hz": 200, "orientation": "+z", "aligned_axis": "z",
                      "aligned_sign": 1, "channels": [{"name": "g", "kind": "gyro",
                                                       "unit": "deg/s"}]})


def test_the_server_publishes_the_schemas(client):
    index = client.get("/agent/schemas")
    assert index.status_code == 200
    assert set(index.json()["schemas"]) == set(schemas.MODELS)
    for name, url in index.json()["schemas"].items():
        response = client.get(url)
        assert response.status_code == 200
        assert response.json() == json.loads(schemas.schema_text(name))
    assert client.get("/agent/schemas/nothing.json").status_code == 404


def test_the_channel_kind_table_in_the_docs_is_the_code_s():
    for doc in ("agent-protocol.md", "run-directory.md"):
        text = (DOCS / doc).read_text(encoding="utf-8")
        for kind, unit in KIND_UNITS.items():
            assert f"| `{kind}` | `{unit}` |" in text, (doc, kind)
