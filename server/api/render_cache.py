"""Rendered response bodies, and a small cache of them keyed by what they were rendered from.

Why: under 200 requests/s the list endpoints each spent 2-3 ms of the one interpreter (pydantic
validating ``list[dict[str, Any]]``, then FastAPI rendering the JSON on the event loop, where
``GET /api/state`` waits behind it), although most polls read data that had not changed since the
last one.  A route here renders its body to bytes in its own worker thread, once per version of
the data, and hands FastAPI a finished :class:`~starlette.responses.Response` (which FastAPI
passes through untouched).

A body is cached under a key (the query parameters) together with a *version*: anything that
changes whenever the data may have, such as :attr:`server.service.storage.Storage.writes` or the
ring's row count.  A lookup with another version renders afresh, so a cached body is never served
after a change; ``max_age_s`` bounds how long a body may be served where the version cannot see
every change (``/metrics``: its counters move every period, its version is time).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

from fastapi.responses import Response
from pydantic import TypeAdapter

JSON_ANY: TypeAdapter[Any] = TypeAdapter(Any)
"""Renders any JSON-able value as FastAPI's own fast path does (pydantic's JSON serialiser: compact,
non-finite floats as ``null``), so a pre-rendered body is the bytes FastAPI would have sent."""


def json_bytes(content: Any) -> bytes:
    """``content`` as JSON bytes, exactly as FastAPI renders a ``dict[str, Any]`` / ``list`` return."""
    return JSON_ANY.dump_json(content)


def json_response(body: bytes) -> Response:
    """A finished ``application/json`` response of ``body`` (already rendered)."""
    return Response(content=body, media_type="application/json")


class RenderCache:
    """Rendered bodies by key, each valid for one version of its data and at most ``max_age_s`` [s].

    Holds at most ``max_entries`` keys (the least recently used goes first), so a client cycling
    through query strings cannot grow it.  Thread-safe; two threads missing at once may both
    render (the later result is kept): the cache never makes a request wait for another's render.
    """

    def __init__(self, max_age_s: float, max_entries: int = 64) -> None:
        if not max_age_s > 0:
            raise ValueError(f"max_age_s: {max_age_s} must be > 0")
        if max_entries < 1:
            raise ValueError(f"max_entries: {max_entries} must be >= 1")
        self.max_age_s = max_age_s
        self.max_entries = max_entries
        self._entries: OrderedDict[Hashable, tuple[Hashable, float, bytes]] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        """Bodies served from the cache (for tests and benchmarks)."""
        self.misses = 0
        """Bodies rendered."""

    def cached(self, key: Hashable, version: Hashable) -> bytes | None:
        """The body for ``key`` at ``version`` if one is cached and fresh (counted a hit), else None
        (not counted: the caller renders through :meth:`get`, which counts)."""
        now = time.monotonic()
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None and entry[0] == version and now - entry[1] < self.max_age_s:
                self._entries.move_to_end(key)
                self.hits += 1
                return entry[2]
        return None

    def get(self, key: Hashable, version: Hashable, render: Callable[[], bytes]) -> bytes:
        """The body for ``key`` at ``version``: cached if rendered at that version less than
        ``max_age_s`` ago, else ``render()`` (called without the lock held), stored and returned.

        ``version`` must be read *before* the data ``render`` reads: then a change that lands
        during the render bumps it past the stored one, and the next lookup renders again.
        """
        body = self.cached(key, version)
        if body is not None:
            return body
        now = time.monotonic()
        body = render()
        with self._lock:
            self.misses += 1
            self._entries[key] = (version, now, body)
            self._entries.move_to_end(key)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)
        return body


LIST_MAX_AGE_S = 1.0
"""``/api/runs`` and ``/api/events`` bodies are keyed on the storage's write count, which sees every
write of this process; this bounds how long one may be served where a write came from elsewhere [s]."""
METRICS_MAX_AGE_S = 0.2
"""A ``/metrics`` body is served for at most this long [s]: a scrape took 4-5 ms of the interpreter
(300 histogram buckets formatted), Prometheus scrapes every few seconds, and the loop's counters
are cumulative, so a body 0.2 s old loses nothing a rate or a delta needs."""


class RouteCaches:
    """The app's render caches, one per route that has one (created by the lifespan)."""

    def __init__(self) -> None:
        self.runs = RenderCache(LIST_MAX_AGE_S)
        self.events = RenderCache(LIST_MAX_AGE_S)
        self.metrics = RenderCache(METRICS_MAX_AGE_S, max_entries=1)
