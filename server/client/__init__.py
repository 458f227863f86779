"""A typed Python client for arcsync's REST API, for scripts and tests.

``ArcsyncClient`` has one method per endpoint and ``wait_*`` helpers that end with the server's
reason instead of waiting forever; refusals raise :class:`Refused` (by status: ``Invalid``,
``Conflict``, ...) carrying the field, the value and the bound the server named.  A leaf: it
imports httpx and the standard library only (never the server's internals), so a script can use
it on any machine that reaches the API.

    from server.client import ArcsyncClient
    with ArcsyncClient("http://127.0.0.1:8000", token_file="data/token") as arc:
        arc.enable()
        move = arc.move([30, 30, 30], duration_s=1.0)
        print(move["metrics"]["max_tracking_error_mm"])
"""

from __future__ import annotations

from server.client.client import ArcsyncClient
from server.client.errors import (
    ArcsyncClientError,
    Conflict,
    Ended,
    InsufficientStorage,
    Invalid,
    NotFound,
    Problem,
    Refused,
    Unauthorized,
    Unavailable,
    WaitTimeout,
    parse_detail,
)

__all__ = [
    "ArcsyncClient",
    "ArcsyncClientError",
    "Conflict",
    "Ended",
    "InsufficientStorage",
    "Invalid",
    "NotFound",
    "Problem",
    "Refused",
    "Unauthorized",
    "Unavailable",
    "WaitTimeout",
    "parse_detail",
]
