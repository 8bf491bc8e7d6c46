"""Oversized and malformed HTTP input on the real server (uvicorn on loopback, raw bytes
through httpx): each is a 4xx whose message says what was expected, never a 5xx."""
from __future__ import annotations

import httpx
import pytest

from app.routes.api_errors import MAX_BODY_BYTES

JSON = {"Content-Type": "application/json"}

# (case, method, path, keyword arguments of httpx, status, words the message must hold)
MALFORMED = [
    ("huge JSON body", "POST", "/api/v1/runs",
     {"content": b'{"station": "' + b"x" * (MAX_BODY_BYTES + 1) + b'"}', "headers": JSON},
     413, None),
    ("deeply nested JSON", "POST", "/api/v1/runs",
     {"content": b"[" * 50_000 + b"]" * 50_000, "headers": JSON}, 400, "expected UTF-8 JSON"),
    ("invalid UTF-8", "POST", "/api/v1/runs", {"content": b'{"station": "\xff\xfe"}',
                                                "headers": JSON}, 400, "expected UTF-8 JSON"),
    ("truncated JSON", "POST", "/api/v1/runs", {"content": b'{"station": ', "headers": JSON},
     422, "JSON decode error"),
    ("wrong content type", "POST", "/api/v1/runs",
     {"content": b"station=bench-1", "headers": {"Content-Type": "text/plain"}}, 422,
     "body"),
    ("JSON where a form is expected", "POST", "/api/v1/imports",
     {"content": b"{}", "headers": JSON}, 422, "body.archive: Field required"),
    ("broken multipart", "POST", "/api/v1/imports",
     {"content": b"--x\r\nnot a part", "headers": {"Content-Type":
                                                   "multipart/form-data; boundary=x"}},
     400, "multipart"),
    ("negative export limit", "GET", "/api/v1/export/calibrations", {"params": {"limit": -1}},
     422, "query.limit: Input should be greater than or equal to 1"),
    ("huge export limit", "GET", "/api/v1/export/calibrations",
     {"params": {"limit": 10**30}}, 422, "query.limit"),
    ("bad cursor", "GET", "/api/v1/export/calibrations", {"params": {"since": "'; DROP"}},
     422, "cursor"),
    ("huge cursor", "GET", "/api/v1/export/calibrations", {"params": {"since": "9" * 5000}},
     422, "cursor"),
    ("huge offset", "GET", "/api/v1/runs", {"params": {"offset": 2**63}}, 422, "query.offset"),
    ("huge run id", "GET", f"/api/v1/runs/{2**31}", {}, 422, "path.run_id"),
    ("huge query string", "GET", "/api/v1/devices", {"params": {"q": "A" * 60_000}}, 422,
     "query.q: String should have at most 32 characters"),
    ("unknown status filter", "GET", "/api/v1/runs", {"params": {"status": "<script>"}}, 422,
     "query.status"),
]


@pytest.fixture
def admin(live_server, admin_login):
    with httpx.Client(base_url=live_server, cookies=admin_login.cookies,
                      headers=admin_login.headers, timeout=30.0) as client:
        yield client


@pytest.mark.parametrize("case, method, path, kwargs, status, expected", MALFORMED,
                         ids=[m[0] for m in MALFORMED])
def test_malformed_request_is_a_clear_4xx(admin, case, method, path, kwargs, status,
                                          expected):
    response = admin.request(method, path, **kwargs)
    assert response.status_code == status, response.text
    if status == 413:  # refused by the body limit before any route: plain text
        assert response.text == "Content Too Large"
    else:
        assert expected in response.json()["detail"]


def test_huge_header_is_refused_by_the_server(live_server):
    # uvicorn (h11) refuses a header block over its limit before the app sees it.
    response = httpx.get(f"{live_server}/api/v1/me", headers={"X-Big": "a" * 100_000})
    assert 400 <= response.status_code < 500
