"""HTTP/1.1 on the wire, as the state server (:mod:`server.api.state_server`) and the API's edge
(:mod:`server.api.edge`) both need it, with nothing but the standard library: the edge's refusals,
a request head framed by its Content-Length, and a stream reader that knows what it holds unread.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Iterable
from dataclasses import dataclass
from typing import SupportsIndex, cast
from urllib.parse import parse_qsl

_REASONS = {
    408: "Request Timeout",
    413: "Content Too Large",
    431: "Request Header Fields Too Large",
    503: "Service Unavailable",
}


def refusal(status: int, detail: str) -> bytes:
    """A complete HTTP/1.1 response that closes the connection, with the service's JSON error body."""
    body = json.dumps({"detail": detail}).encode()
    head = (
        f"HTTP/1.1 {status} {_REASONS[status]}\r\ncontent-type: application/json\r\n"
        f"content-length: {len(body)}\r\nconnection: close\r\n\r\n"
    )
    return head.encode("latin-1") + body


@dataclass
class RequestHead:
    """What the state server needs of a request head."""

    method: str
    path: str
    keep_alive: bool
    content_length: int
    simple: bool
    """Read to its end by its head and Content-Length alone (no chunks, upgrade, expect, HEAD)."""
    query: str = ""
    """The target's query string (after ``?``), raw."""


def parse_head(head: bytes) -> RequestHead | None:
    """A request head (request line and headers, ending in a blank line); None if it is not one
    this process can frame (the API then sees it unchanged and answers it as before)."""
    try:
        lines = head.decode("latin-1").split("\r\n")
        method, target, version = lines[0].split(" ")
    except ValueError:
        return None
    if version not in ("HTTP/1.1", "HTTP/1.0") or not target.startswith("/"):
        return None
    fields: dict[str, str] = {}
    for line in lines[1:]:
        if not line:
            continue
        name, sep, value = line.partition(":")
        name = name.strip().lower()
        if not sep or not name or name in fields:
            return None  # a repeated field (two Content-Lengths, say) is the API's to refuse
        fields[name] = value.strip()
    connection = fields.get("connection", "").lower()
    keep_alive = "close" not in connection and (version == "HTTP/1.1" or "keep-alive" in connection)
    length_text = fields.get("content-length", "0")
    if not length_text.isdigit():
        return None
    simple = not ({"transfer-encoding", "upgrade", "expect"} & fields.keys()) and method not in ("HEAD", "CONNECT")
    path, _, query = target.partition("?")
    return RequestHead(method, path, keep_alive, int(length_text), simple, query)


TOKEN_PARAMS = frozenset({"token", "access_token", "auth", "authorization", "api_key", "apikey", "bearer"})
"""Query parameter names (case-insensitive) read as carrying a token: never accepted
(:mod:`server.api.query_tokens`)."""


def token_param(query: str) -> str | None:
    """The first token-like parameter name in ``query`` (a raw query string), or None."""
    for name, _value in parse_qsl(query, keep_blank_values=True):
        if name.lower() in TOKEN_PARAMS:
            return name
    return None


class CountingReader(asyncio.StreamReader):
    """A stream reader that knows whether bytes have arrived that nobody has read yet."""

    def __init__(self, limit: int) -> None:
        super().__init__(limit=limit)
        self.fed = 0
        self.taken = 0

    def feed_data(self, data: Iterable[SupportsIndex]) -> None:
        self.fed += len(cast(bytes, data))  # the transport feeds what it received: bytes
        super().feed_data(data)

    async def read(self, n: int = -1) -> bytes:
        data = await super().read(n)
        self.taken += len(data)
        return data

    @property
    def unread(self) -> int:
        """Bytes received and not yet read [bytes]."""
        return self.fed - self.taken
