"""``/metrics``: the loop's counters and histograms in Prometheus's text format (see
:mod:`server.api.prometheus`)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from server.api.deps import MetricsRegistry
from server.api.prometheus import exposition

router = APIRouter()


# Sync, so it runs in the thread pool: it reads shared memory only, like /api/state, but
# prometheus_client renders its ~320 samples in about 2 ms (the hand-written text took 0.16 ms),
# and on the event loop that would hold /api/state and the e-stop behind every scrape.  In a
# thread the event loop gets the GIL back every switch interval (0.5 ms, see server.api.app).
@router.get("/metrics", response_class=PlainTextResponse)
def metrics(registry: MetricsRegistry) -> str:
    return exposition(registry)
