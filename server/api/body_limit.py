"""The body limit inside the app: a request whose declared body is too large is refused unread.

A plain ASGI middleware, like :mod:`server.api.security_headers`: Starlette's
``@app.middleware("http")`` wraps every request in a task and streams, which cost about a
millisecond per request here.
"""

from __future__ import annotations

from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send


class BodyLimit:
    """Refuse a request whose declared body is above ``max_bytes`` (413) before it is read.

    Under ``arcsync serve`` the HTTP protocol has refused it already (server.api.edge, which also
    bounds chunked bodies); this keeps the app bounded under any other ASGI server or test client.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            for name, value in scope["headers"]:
                if name == b"content-length":
                    length = value.decode("latin-1")
                    if not length.isdigit() or int(length) > self.max_bytes:
                        response = JSONResponse(
                            {"detail": f"body: {length} bytes is above the limit of {self.max_bytes} bytes"}, 413
                        )
                        await response(scope, receive, send)
                        return
        await self.app(scope, receive, send)
