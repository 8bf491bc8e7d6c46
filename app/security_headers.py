"""Security headers on every response (docs/security.md, Headers).

- Content-Security-Policy: scripts only from this server's /static (no inline script, no
  eval: htmx is configured by its meta tag with allowEval false), no plugins, no framing
  (`frame-ancestors 'none'`), forms and fetches only to this origin. Styles allow
  'unsafe-inline' because plotly.js writes its chart styles into <style> elements and style
  attributes at run time; a style cannot run code.
- X-Content-Type-Options nosniff, Referrer-Policy same-origin, X-Frame-Options DENY (for
  browsers that predate frame-ancestors).
- Strict-Transport-Security when this server terminates TLS itself. Behind a TLS proxy the
  proxy sets it (Caddy does by default; docs/deploy.md has the nginx line).
A pure ASGI middleware: it wraps the response's start message only, so server-sent event
streams pass through unbuffered.
"""
from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

CONTENT_SECURITY_POLICY = "; ".join([
    "default-src 'self'",
    "script-src 'self'",
    "style-src 'self' 'unsafe-inline'",
    "img-src 'self' data: blob:",
    "font-src 'self'",
    "connect-src 'self'",
    "object-src 'none'",
    "base-uri 'none'",
    "form-action 'self'",
    "frame-ancestors 'none'",
])
HSTS = "max-age=31536000; includeSubDomains"


def security_headers(*, tls: bool) -> list[tuple[bytes, bytes]]:
    headers = {"content-security-policy": CONTENT_SECURITY_POLICY,
               "x-content-type-options": "nosniff",
               "referrer-policy": "same-origin",
               "x-frame-options": "DENY"}
    if tls:
        headers["strict-transport-security"] = HSTS
    return [(k.encode(), v.encode()) for k, v in headers.items()]


class SecurityHeaders:
    """Adds `security_headers` to every HTTP response (a route's own value wins)."""

    def __init__(self, app: ASGIApp, *, tls: bool) -> None:
        self.app = app
        self.headers = security_headers(tls=tls)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                present = {name.lower() for name, _ in message.get("headers", [])}
                message["headers"] = [*message.get("headers", []),
                                      *(h for h in self.headers if h[0] not in present)]
            await send(message)

        await self.app(scope, receive, send_with_headers)
