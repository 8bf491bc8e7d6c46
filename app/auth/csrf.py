"""CSRF tokens: per session, HMAC-SHA256(secret_key, session cookie), never stored.

A state-changing request carried by the session cookie must also carry this token, in the
X-CSRF-Token header (htmx, scripts) or a `csrf_token` form field (plain forms). Another site
can make a browser send the cookie but cannot read the page that holds the token.
"""
from __future__ import annotations

import base64
import hashlib
import hmac

from fastapi import Request

CSRF_HEADER = "X-CSRF-Token"
CSRF_FIELD = "csrf_token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
FORM_TYPES = ("application/x-www-form-urlencoded", "multipart/form-data")


def token_for(secret_key: str, session_cookie: str) -> str:
    digest = hmac.new(secret_key.encode(), b"csrf:" + session_cookie.encode(),
                      hashlib.sha256).digest()
    return base64.urlsafe_b64encode(digest).decode().rstrip("=")


async def submitted_token(request: Request) -> str:
    """The token the request carries: the header, else a form body's field."""
    header = request.headers.get(CSRF_HEADER)
    if header:
        return header
    if request.headers.get("content-type", "").startswith(FORM_TYPES):
        # Starlette caches the parsed form on the request, so the route's Form(...)
        # parameters still read it afterwards.
        return str((await request.form()).get(CSRF_FIELD) or "")
    return ""


async def is_valid(request: Request, expected: str) -> bool:
    return hmac.compare_digest(await submitted_token(request), expected)
