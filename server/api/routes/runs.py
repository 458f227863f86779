"""Recorded runs (list, one, its trace as CSV) and the event log, read from SQLite.

The two lists are paged: ``limit`` bounds a page, and a cursor picks where it starts, so that a
client walking the pages sees every row once even while new ones are written:

- ``/api/runs``: newest first; the next page is ``before_id=<the last id of this page>``
  (``offset`` stays for today's clients, and shifts when a run is created meanwhile);
- ``/api/events``: oldest first from ``since_id`` (a poller passes the last id it saw); or with
  ``before_id`` the newest ``limit`` events below it, oldest first (paging back from the newest:
  the next page is ``before_id=<the first id of this page>``).

Their bodies are rendered once per version of the database (:mod:`server.api.render_cache`): a
poll that finds nothing written since the last one is served the bytes rendered then.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from fastapi.responses import Response, StreamingResponse

from server.api.deps import Caches, Svc
from server.api.render_cache import json_bytes, json_response
from server.api.schemas import MAX_ID, Id

router = APIRouter()


MAX_RUNS_PAGE = 1000
"""Most runs in one page of ``/api/runs``."""
MAX_EVENTS_PAGE = 10000
"""Most events in one page of ``/api/events``."""


# The response_model keeps the OpenAPI document as it was; the body is rendered here, in the
# worker thread, and FastAPI passes a Response through without validating or rendering it again.
@router.get("/api/runs", response_model=list[dict[str, Any]])
def list_runs(
    svc: Svc,
    caches: Caches,
    limit: Annotated[int, Query(ge=1, le=MAX_RUNS_PAGE)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
    kind: Annotated[str | None, Query(max_length=32)] = None,
    before_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
) -> Response:
    version = svc.storage.writes  # read before the query: a write meanwhile makes the next poll render
    body = caches.runs.get(
        (limit, offset, kind, before_id),
        version,
        lambda: json_bytes(svc.storage.list_runs(limit=limit, offset=offset, kind=kind, before_id=before_id)),
    )
    return json_response(body)


@router.get("/api/runs/{run_id}")
def get_run(run_id: Id, svc: Svc) -> dict[str, Any]:
    return svc.storage.get_run(run_id)


@router.get("/api/runs/{run_id}/trace.csv")
def get_trace_csv(run_id: Id, svc: Svc) -> StreamingResponse:
    svc.storage.get_run(run_id)  # a missing run is refused (404) before the stream starts
    lines: Iterator[str] = svc.storage.trace_csv(run_id)
    return StreamingResponse(
        lines, media_type="text/csv", headers={"Content-Disposition": f'attachment; filename="run-{run_id}.csv"'}
    )


@router.get("/api/events", response_model=list[dict[str, Any]])
def list_events(
    svc: Svc,
    caches: Caches,
    since_id: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
    limit: Annotated[int, Query(ge=1, le=MAX_EVENTS_PAGE)] = 200,
    kind: Annotated[str | None, Query(max_length=32)] = None,
    before_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
    order: Annotated[Literal["asc", "desc"], Query(description="desc: the newest first")] = "asc",
) -> Response:
    version = svc.storage.writes
    newest_first = order == "desc"
    body = caches.events.get(
        (since_id, limit, kind, before_id, newest_first),
        version,
        lambda: json_bytes(
            svc.storage.list_events(
                since_id=since_id, limit=limit, kind=kind, before_id=before_id, newest_first=newest_first
            )
        ),
    )
    return json_response(body)
