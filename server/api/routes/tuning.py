"""Tuning campaigns: start one offline (202), read its progress and results, its Pareto figure."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter
from fastapi.responses import FileResponse

from server.api.deps import Actor, Svc
from server.api.schemas import Id
from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.requests import TuningCreate

router = APIRouter()


@router.post("/api/tuning", status_code=202)
def post_tuning(body: TuningCreate, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.start_tuning(body, actor)


@router.get("/api/tuning/{tuning_id}")
def get_tuning(tuning_id: Id, svc: Svc) -> dict[str, Any]:
    return svc.tuning.require(tuning_id).public()


@router.post("/api/tuning/{tuning_id}/apply")
def post_tuning_apply(tuning_id: Id, svc: Svc, actor: Actor) -> dict[str, Any]:
    """Apply the best point to ARC (at standstill, through the gains API) and save it as a new config."""
    return svc.apply_tuning(tuning_id, actor)


@router.get("/api/tuning/{tuning_id}/pareto.png", response_class=FileResponse)
def get_tuning_pareto(tuning_id: Id, svc: Svc) -> FileResponse:
    found = svc.tuning.require(tuning_id)
    figure = (found.results or {}).get("figure")
    if not figure or not Path(figure).is_file():
        raise ServiceError(Reason.NOT_FOUND, f"tuning/{tuning_id}: no Pareto figure yet (state {found.state})")
    return FileResponse(figure, media_type="image/png")
