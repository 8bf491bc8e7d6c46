"""One URL serves the page or, for an htmx request, only its fragment; everything escaped.
In-process (FastAPI's TestClient) on both databases, with tests/app's fixtures."""
from __future__ import annotations

import pytest

HTMX = {"HX-Request": "true"}


@pytest.mark.parametrize("url, fragment_marker", [
    ("/", "<h2>Stations</h2>"),
    ("/runs/new", '<form id="start-form"'),
    ("/stations", "<div class=\"grid\">"),
])
def test_page_or_fragment_by_the_hx_request_header(client_as, url, fragment_marker):  # noqa: F811
    client = client_as("operator")
    page = client.get(url)
    fragment = client.get(url, headers=HTMX)
    assert page.status_code == fragment.status_code == 200
    assert page.text.startswith("<!doctype html>") and fragment_marker in page.text
    assert "<html" not in fragment.text and fragment_marker in fragment.text


def test_values_are_escaped(client_as):  # noqa: F811
    response = client_as("operator").get("/runs/new",
                                         params={"device_serial": "<script>alert(1)</script>"})
    assert "<script>alert(1)</script>" not in response.text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in response.text


def test_an_unknown_device_is_a_readable_404(client_as):  # noqa: F811
    response = client_as("qa").get("/devices/NO-SUCH-UNIT")
    assert response.status_code == 404
    assert "no device with serial" in response.text and "<!doctype html>" in response.text
