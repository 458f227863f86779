"""Recorded runs (list, one, its trace as CSV) and the event log, read from SQLite."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from server.api.deps import Svc
from server.api.schemas import MAX_ID, Id

router = APIRouter()


@router.get("/api/runs")
def list_runs(
    svc: Svc,
    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
    kind: Annotated[str | None, Query(max_length=32)] = None,
) -> list[dict[str, Any]]:
    return svc.storage.list_runs(limit=limit, offset=offset, kind=kind)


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


@router.get("/api/events")
def list_events(
    svc: Svc,
    since_id: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
    limit: Annotated[int, Query(ge=1, le=10000)] = 200,
    kind: Annotated[str | None, Query(max_length=32)] = None,
) -> list[dict[str, Any]]:
    return svc.storage.list_events(since_id=since_id, limit=limit, kind=kind)
