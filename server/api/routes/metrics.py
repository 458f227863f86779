"""``/metrics``: the loop's counters and histograms in Prometheus's text format (see
:mod:`server.api.prometheus`).

A body is rendered at most every :data:`server.api.render_cache.METRICS_MAX_AGE_S` and in a
worker thread: formatting the three histograms took 4-5 ms, and on the event loop every request
(``GET /api/state`` among them) waited that long behind it.  A scrape within that time of the
last render is answered from the event loop at once with the same bytes.
"""

from __future__ import annotations

import anyio.to_thread
from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from server.api.deps import Caches, MetricsRegistry
from server.api.prometheus import exposition

router = APIRouter()


@router.get("/metrics", response_class=PlainTextResponse)
async def metrics(registry: MetricsRegistry, caches: Caches) -> PlainTextResponse:
    cache = caches.metrics
    body = cache.cached("metrics", None)
    if body is None:
        body = await anyio.to_thread.run_sync(cache.get, "metrics", None, lambda: exposition(registry).encode("utf-8"))
    return PlainTextResponse(body)  # text/plain; charset=utf-8, as always
