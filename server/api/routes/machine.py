"""The machine: health, state, and the commands (enable, disable, reset, stop, e-stop, jog).

Enable, disable, reset and jog need the write token; stop and e-stop admit anyone (see
:func:`server.api.deps.stopper`).  ``/healthz`` and ``/api/state`` read shared memory only.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response

from server.api.deps import Actor, Stopper, Svc
from server.api.refusals import http_status
from server.api.render_cache import json_response
from server.api.state_doc import render_json, state_document
from server.machine.refusal import Reason
from server.service.requests import JogCommand

router = APIRouter()


# ---- health, state ----------------------------------------------------------------------
@router.get(
    "/healthz",
    responses={http_status(Reason.UNAVAILABLE): {"description": "the loop is not running or its heartbeat is late"}},
)
def healthz(svc: Svc) -> JSONResponse:
    alive = svc.loop.process.is_alive()
    stalled = svc.loop_stalled()
    # storage.low_disk refuses moves but is not the loop's health: it does not make this 503.
    body = {
        "ok": stalled is None,
        "loop_alive": alive,
        "storage": svc.storage_status(),
        "estop_port": None if svc.estop_port is None else svc.estop_port.port,
        **({"fault": stalled} if stalled is not None else {}),
    }
    return JSONResponse(body, status_code=200 if stalled is None else http_status(Reason.UNAVAILABLE))


# async: it reads shared memory only (no loop round trip, no database), so it runs on the
# event loop and skips the thread-pool hop the other endpoints pay.  Under ``arcsync serve`` the
# state server (server.api.state_server) answers it first; this route serves it where that
# process does not run (another ASGI server, a test client) and on connections it passes on.
@router.get("/api/state", response_model=dict[str, Any])
async def get_state(svc: Svc) -> Response:
    return json_response(render_json(state_document(svc.view)))


# ---- machine commands -------------------------------------------------------------------
# (No docstrings on the endpoints: FastAPI would put them in the OpenAPI document.)
@router.post("/api/enable", summary="enable the machine")
def post_enable(svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.command("enable", actor=actor)


@router.post("/api/disable", summary="disable the machine")
def post_disable(svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.command("disable", actor=actor)


@router.post("/api/reset", summary="reset the machine")
def post_reset(svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.command("reset", actor=actor)


@router.post("/api/stop", summary="stop the machine under control (no token needed)")
def post_stop(svc: Svc, actor: Stopper) -> dict[str, Any]:
    return svc.command("stop", actor=actor)


# E-stop does not queue behind other requests for the thread pool: it runs on the event loop
# at once. It blocks it for the loop round trip and the audit write (a few ms), which is the
# right trade for the one command that must never wait.  No token: anyone may stop.
@router.post("/api/estop", summary="estop the machine (no token needed)")
async def post_estop(svc: Svc, actor: Stopper) -> dict[str, Any]:
    return svc.command("estop", actor=actor)


@router.post("/api/jog", summary="jog all axes together while renewed (dead-man)")
def post_jog(body: JogCommand, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.jog(body, actor=actor)


@router.post("/api/following-error/reset")
def reset_peak(svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.reset_peak_following_error(actor)
