"""Security headers on every HTTP response: no other page may frame ours, and ours load nothing
from anywhere but this server.

A plain ASGI middleware (like :mod:`server.api.body_limit`: Starlette's ``@app.middleware`` costs about
a millisecond a request).  A response that sets its own ``content-security-policy`` or
``x-frame-options`` keeps them: the viser page at ``/viser/`` must be framed by our own landing
page (``frame-ancestors 'self'``), and it runs viser's inline bundle, which the strict policy
below would block.
"""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

STRICT_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
    "connect-src 'self'; font-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; "
    "frame-src 'self'; frame-ancestors 'none'"
)
"""The policy of every page but viser's: scripts, styles and connections from this origin only,
and no framing by anyone (``frame-ancestors 'none'``, with ``X-Frame-Options: DENY`` for old browsers)."""

DEFAULT_HEADERS: tuple[tuple[bytes, bytes], ...] = (
    (b"content-security-policy", STRICT_CSP.encode()),
    (b"x-frame-options", b"DENY"),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"cross-origin-opener-policy", b"same-origin"),
)


class SecurityHeaders:
    """Adds :data:`DEFAULT_HEADERS` to every HTTP response that does not set them itself."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {name.lower() for name, _ in headers}
                headers.extend((name, value) for name, value in DEFAULT_HEADERS if name not in present)
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)
