"""Motion programs: start one (checked whole first), list them, read one with its per-cycle
metrics, stop it at the end of its cycle, or abort it now (a controlled stop)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import Response

from server.api.deps import Actor, Svc
from server.api.render_cache import json_bytes, json_response
from server.api.schemas import Id
from server.service.requests import ProgramCreate

router = APIRouter()


@router.post("/api/programs", status_code=202, summary="start a program of moves and dwells, checked whole first")
def post_program(body: ProgramCreate, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.programs.start(body, actor).public()


@router.get("/api/programs", response_model=list[dict[str, Any]])
def list_programs(svc: Svc, limit: Annotated[int, Query(ge=1, le=1000)] = 50) -> Response:
    return json_response(json_bytes(svc.programs.recent(limit)))


@router.get("/api/programs/{program_id}")
def get_program(program_id: Id, svc: Svc) -> dict[str, Any]:
    return svc.programs.get(program_id)


@router.post("/api/programs/{program_id}/stop", summary="end the program at the end of the cycle under way")
def stop_program(program_id: Id, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.programs.stop(program_id, actor)


@router.post("/api/programs/{program_id}/abort", summary="end the program now with a controlled stop")
def abort_program(program_id: Id, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.programs.abort(program_id, actor)
