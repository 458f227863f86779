"""``/metrics``: the loop's counters and histograms in Prometheus's text format (see
:mod:`server.api.prometheus`)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from server.api.deps import MetricsRegistry
from server.api.prometheus import exposition

router = APIRouter()


@router.get("/metrics", response_class=PlainTextResponse)
async def metrics(registry: MetricsRegistry) -> str:  # shared memory only, like /api/state
    return exposition(registry)
