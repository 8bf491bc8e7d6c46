"""schemathesis against our OpenAPI schema: for every route, generated valid and invalid
requests from a logged-in admin (session cookie + CSRF header) and from a read-only export
token, sent to the real app under uvicorn on both databases. No 5xx, no undocumented status,
no response that breaks the schema.

schemathesis's negative_data_rejection is left out: it also negates the security schemes,
which the session sent here then satisfies anyway, so it flags accepted valid requests.

Bounded and derandomised: EXAMPLES_PER_OPERATION examples per route and mode, the same ones
on every run.
"""
from __future__ import annotations

import pytest
import requests
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import checks
from schemathesis.generation import GenerationMode

from app.services import tokens

EXAMPLES_PER_OPERATION = 6
CHECKS = [checks.not_a_server_error, checks.status_code_conformance,
          checks.content_type_conformance, checks.response_headers_conformance,
          checks.response_schema_conformance]
# Ids of the records the seeded database holds, so some requests reach a 200 and its schema.
SEEDED_PATH_PARAMETERS = {"run_id": 1, "calibration_id": 1, "serial": "WIMU-0001", "index": 0}


def _operations(schema):
    return [result.ok() for result in schema.get_all_operations()]


def _fuzz(operation, session: requests.Session, base_url: str, mode: GenerationMode,
          path_parameters: dict | None = None) -> None:
    known = {k: v for k, v in (path_parameters or {}).items()
             if k in {p.name for p in operation.path_parameters}}

    @settings(max_examples=EXAMPLES_PER_OPERATION, derandomize=True, database=None,
              deadline=None, suppress_health_check=list(HealthCheck))
    @given(case=operation.as_strategy(mode, path_parameters=known or None))
    def run(case):
        case.call_and_validate(base_url=base_url, session=session, checks=CHECKS)

    run()


@pytest.fixture
def api_schema(app, completed_run):
    completed_run()  # run 1 with calibrations, device WIMU-0001
    return schemathesis.openapi.from_asgi("/openapi.json", app)


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE],
                         ids=["valid", "invalid"])
def test_every_route_as_admin(api_schema, live_server, admin_login, mode):
    session = requests.Session()
    session.cookies.update(admin_login.cookies)
    session.headers.update(admin_login.headers)
    for operation in _operations(api_schema):
        _fuzz(operation, session, live_server, mode, SEEDED_PATH_PARAMETERS
              if mode is GenerationMode.POSITIVE else None)
    # The fuzzed admin session is still alive, so the later routes were really exercised.
    assert session.get(f"{live_server}/api/v1/me").json()["username"] == admin_login.username


def test_every_read_with_an_export_token(api_schema, live_server, session_factory):
    with session_factory() as db:
        _token, plaintext = tokens.create_token(db, "fuzz-reader", "export", "tests")
        db.commit()
    session = requests.Session()
    session.headers["Authorization"] = f"Bearer {plaintext}"
    reads = [op for op in _operations(api_schema) if op.method.upper() == "GET"]
    assert len(reads) >= 10
    for operation in reads:
        _fuzz(operation, session, live_server, GenerationMode.POSITIVE, SEEDED_PATH_PARAMETERS)
