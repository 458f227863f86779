"""Moves: queue one (202), list the latest, read one, cancel one.

The move book is the service's (``svc.moves``); a move that is not in it is a refusal of reason
``not_found``.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import Response

from server.api.deps import Actor, Svc
from server.api.render_cache import json_bytes, json_response
from server.api.schemas import Id
from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.requests import MoveCreate

router = APIRouter()


@router.post("/api/moves", status_code=202)
def post_move(body: MoveCreate, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.queue_move(body, actor=actor)


# Rendered here, in the worker thread (see server.api.render_cache): FastAPI would validate the
# list and render it again on the event loop.  Not cached: a move's state changes every period.
@router.get("/api/moves", response_model=list[dict[str, Any]])
def list_moves(svc: Svc, limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> Response:
    return json_response(json_bytes(svc.moves.recent(limit)))


@router.get("/api/moves/{move_id}")
def get_move(move_id: Id, svc: Svc) -> dict[str, Any]:
    move = svc.moves.get(move_id)
    if move is None:
        raise ServiceError(Reason.NOT_FOUND, f"moves/{move_id}: no such move")
    return move


@router.delete("/api/moves/{move_id}")
def cancel_move(move_id: Id, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.cancel_move(move_id, actor=actor)
