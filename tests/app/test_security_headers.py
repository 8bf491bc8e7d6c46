"""Every response carries the security headers (app/security_headers.py): pages, the API,
static files, probes, errors; HSTS only when the server terminates TLS itself."""
from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.security_headers import CONTENT_SECURITY_POLICY
from tests.lab_tls import lab_ca_files


@pytest.mark.parametrize("path, status", [
    ("/login", 200), ("/api/v1/devices", 401), ("/healthz", 200),
    ("/static/js/wimucal.js", 200), ("/no-such-page", 404)])
def test_every_response_carries_the_headers(client, path, status):
    response = client.get(path, follow_redirects=False)
    assert response.status_code == status
    assert response.headers["content-security-policy"] == CONTENT_SECURITY_POLICY
    assert response.headers["x-content-type-options"] == "nosniff"
    assert response.headers["referrer-policy"] == "same-origin"
    assert response.headers["x-frame-options"] == "DENY"
    assert "strict-transport-security" not in response.headers  # plain HTTP: never HSTS


def test_the_policy_allows_no_inline_script_eval_or_framing():
    directives = dict(d.split(" ", 1) for d in CONTENT_SECURITY_POLICY.split("; "))
    assert directives["script-src"] == "'self'"
    assert "unsafe" not in directives["script-src"] and "unsafe-eval" not in CONTENT_SECURITY_POLICY
    assert directives["frame-ancestors"] == "'none'" and directives["object-src"] == "'none'"


def test_hsts_when_the_server_terminates_tls(settings, tmp_path):
    files = lab_ca_files(tmp_path / "tls", "127.0.0.1")
    tls_settings = settings.model_copy(update={"tls_certfile": files.certfile,
                                               "tls_keyfile": files.keyfile})
    with TestClient(create_app(tls_settings), base_url="https://testserver") as client:
        response = client.get("/login")
    assert response.headers["strict-transport-security"] == "max-age=31536000; includeSubDomains"
