"""The OpenAPI schema marks the security of every route, and each route enforces it."""
from __future__ import annotations

import pytest

# Nothing in the schema is public: the login form, /docs and /openapi.json are outside it.
SAFE = {"get", "head", "options"}


@pytest.fixture
def schema(client):
    return client.get("/openapi.json").json()


def _operations(schema):
    for path, item in schema["paths"].items():
        for method, operation in item.items():
            yield path, method, operation


def test_every_route_has_security(schema):
    schemes = schema["components"]["securitySchemes"]
    assert schemes["SessionCookie"] == {**schemes["SessionCookie"], "type": "apiKey",
                                        "in": "cookie", "name": "wimucal_session"}
    assert schemes["BearerToken"]["scheme"] == "bearer"
    operations = list(_operations(schema))
    assert len(operations) >= 20
    unmarked = [(m, p) for p, m, op in operations if not op.get("security")]
    assert unmarked == []


def test_writes_take_only_the_session_and_reads_also_a_token(schema):
    for path, method, operation in _operations(schema):
        names = {name for requirement in operation["security"] for name in requirement}
        if method not in SAFE or path in ("/api/v1/me", "/api/v1/audit", "/api/v1/users",
                                          "/api/v1/tokens"):
            assert names == {"SessionCookie"}, (method, path)
        else:
            assert names == {"SessionCookie", "BearerToken"}, (method, path)
        assert {"401", "403"} <= set(operation["responses"]), (method, path)


def test_every_route_refuses_an_anonymous_request(client, schema):
    """The marking is not only documentation: each operation answers 401 without credentials."""
    for path, method, _ in _operations(schema):
        url = path.replace("{", "").replace("}", "")  # any value: auth comes first
        response = client.request(method, url, json={})
        assert response.status_code == 401, (method, path, response.text)
        assert response.headers["www-authenticate"], (method, path)
