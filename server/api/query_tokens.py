"""No token in a query string: refused at the door, and never written to the access log.

A URL is logged (uvicorn's access log, a proxy's, the browser's history) and sent on in
``Referer`` headers; a token in it is a token given away.  The API takes the token only in the
``Authorization`` header (or the console's HttpOnly cookie), so a request whose query names a
token-like parameter is refused with 400 before any route runs, and the access log shows such a
parameter's value as ``***`` (:class:`RedactTokens`, on the ``uvicorn.access`` logger).

A plain ASGI middleware, like :mod:`server.api.body_limit`.  WebSocket handshakes are held to the
same rule (closed before accept).
"""

from __future__ import annotations

import json
import logging

from starlette.types import ASGIApp, Receive, Scope, Send

from server.api.http_wire import TOKEN_PARAMS, token_param

REDACTED = "***"
REFUSAL = (
    "query: {name}: tokens are never accepted in a query string (it is logged and passed on); "
    "send 'Authorization: Bearer <token>'"
)


def redact_query(path_and_query: str) -> str:
    """``path?query`` with the values of token-like parameters replaced by :data:`REDACTED`."""
    path, sep, query = path_and_query.partition("?")
    if not sep:
        return path_and_query
    parts = []
    for part in query.split("&"):
        name, eq, _value = part.partition("=")
        parts.append(f"{name}={REDACTED}" if eq and name.lower() in TOKEN_PARAMS else part)
    return path + "?" + "&".join(parts)


class RefuseQueryTokens:
    """Answers 400 to any request whose query string carries a token-like parameter."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        name = token_param(scope.get("query_string", b"").decode("latin-1"))
        if name is None:
            await self.app(scope, receive, send)
            return
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008, "reason": "no token in a query string"})
            return
        body = json.dumps({"detail": REFUSAL.format(name=name)}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
        await send({"type": "http.response.start", "status": 400, "headers": headers})
        await send({"type": "http.response.body", "body": body})


class RedactTokens(logging.Filter):
    """On uvicorn's access log: the logged path's token-like query values become :data:`REDACTED`."""

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        if isinstance(args, tuple) and len(args) >= 3 and isinstance(args[2], str) and "?" in args[2]:
            record.args = (*args[:2], redact_query(args[2]), *args[3:])
        return True


def install_log_redaction() -> None:
    """Put :class:`RedactTokens` on the ``uvicorn.access`` logger (once)."""
    access = logging.getLogger("uvicorn.access")
    if not any(isinstance(f, RedactTokens) for f in access.filters):
        access.addFilter(RedactTokens())
