"""The scope: arm a triggered capture, read its state, disarm it; list and read captures, and
download a capture's rows as CSV (a capture is a run of kind ``capture``)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import Response, StreamingResponse

from server.api.deps import Actor, Svc
from server.api.render_cache import json_bytes, json_response
from server.api.schemas import Id
from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.requests import ScopeArm
from server.service.service import Service

router = APIRouter()


@router.post("/api/scope", summary="arm the scope: a level crossing on a trace column, or an event")
def arm_scope(body: ScopeArm, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.arm_scope(body, actor)


@router.get("/api/scope")
def get_scope(svc: Svc) -> dict[str, Any]:
    return svc.scope.state()


@router.delete("/api/scope", summary="disarm the scope (a capture being collected is dropped)")
def disarm_scope(svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.disarm_scope(actor)


@router.get("/api/captures", response_model=list[dict[str, Any]])
def list_captures(svc: Svc, limit: Annotated[int, Query(ge=1, le=1000)] = 50) -> Response:
    return json_response(json_bytes(svc.storage.list_runs(limit=limit, kind="capture")))


def _capture(svc: Service, capture_id: int) -> dict[str, Any]:
    run = svc.storage.get_run(capture_id)
    if run["kind"] != "capture":
        raise ServiceError(Reason.NOT_FOUND, f"captures/{capture_id}: run {capture_id} is a {run['kind']} run")
    return run


def _csv(svc: Service, capture_id: int) -> StreamingResponse:
    _capture(svc, capture_id)  # a missing capture is refused (404) before the stream starts
    lines: Iterator[str] = svc.storage.trace_csv(capture_id)
    headers = {"Content-Disposition": f'attachment; filename="capture-{capture_id}.csv"'}
    return StreamingResponse(lines, media_type="text/csv", headers=headers)


# Before /api/captures/{id}: that path would take "5.csv" as an id and refuse it.
@router.get("/api/captures/{capture_id}.csv", summary="a capture's rows as CSV")
def get_capture_csv(capture_id: Id, svc: Svc) -> StreamingResponse:
    return _csv(svc, capture_id)


@router.get("/api/captures/{capture_id}/csv", summary="a capture's rows as CSV")
def get_capture_csv_path(capture_id: Id, svc: Svc) -> StreamingResponse:
    return _csv(svc, capture_id)


@router.get("/api/captures/{capture_id}")
def get_capture(capture_id: Id, svc: Svc) -> dict[str, Any]:
    return _capture(svc, capture_id)
