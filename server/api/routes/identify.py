"""Identification on the live machine: run one (waiting for the fit, or 202 at once), read it, apply it."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from server.api.deps import Actor, Svc
from server.api.refusals import http_status
from server.api.schemas import Id
from server.machine.refusal import Reason
from server.service.requests import IdentifyRequest

router = APIRouter()

POLL_S = 0.1
"""How often a waiting ``POST /api/identify`` looks whether its session has finished [s]."""

OUTCOME_REASONS = {"aborted": Reason.CONFLICT, "failed": Reason.INVALID}
"""A session that ended without a fit, by its state: the reason its answer is refused with."""


@router.post("/api/identify", summary="identify θ1, θ2 and friction per axis on the live machine")
async def post_identify(body: IdentifyRequest, svc: Svc, actor: Actor, wait: bool = True) -> JSONResponse:
    """Run the excitation and answer with the fit (``wait=false``: answer 202 at once and
    follow ``GET /api/identify/{id}``).  Waiting costs no worker thread: the session runs on
    its own, this only polls it."""
    session = await run_in_threadpool(svc.identify.start, body, actor)
    if not wait:
        return JSONResponse(session.public(), 202)
    while not session.done.is_set():
        await asyncio.sleep(POLL_S)
    public = session.public()
    reason = OUTCOME_REASONS.get(session.state)
    if reason is not None:
        return JSONResponse({"detail": session.message, "identification": public}, http_status(reason))
    return JSONResponse(public, 200)


@router.get("/api/identify/{session_id}")
def get_identify(session_id: Id, svc: Svc) -> dict[str, Any]:
    return svc.identify.get(session_id).public()


@router.post("/api/identify/{run_id}/apply", summary="apply an identification's nominal values and boxes")
def apply_identify(run_id: Id, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.identify.apply(run_id, actor)
