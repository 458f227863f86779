"""The machine: health, state, and the commands (enable, disable, reset, stop, e-stop, jog).

Enable, disable, reset and jog need the write token; stop and e-stop admit anyone (see
:func:`server.api.deps.stopper`).  ``/healthz`` and ``/api/state`` read shared memory only.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from server.api.deps import Actor, Stopper, Svc
from server.api.refusals import http_status
from server.api.rows import vec
from server.machine.refusal import Reason
from server.machine.trace import COL
from server.service.recorder import state_of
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
# event loop and skips the thread-pool hop the other endpoints pay.
@router.get("/api/state")
async def get_state(svc: Svc) -> dict[str, Any]:
    row = svc.latest()
    status = svc.machine_status()
    stalled = svc.loop_stalled()
    if stalled is not None:
        # The last row says what the loop last did, not what it does now: nobody is in control.
        status = {**status, "fault": stalled}
    return {
        "state": state_of(row) if stalled is None else "fault",
        "braking": bool(status.get("braking")),
        "tick": int(row[COL["tick"]]),
        "t_s": float(row[COL["t_s"]]),
        "positions_mm": vec(row, "measured_mm"),
        "desired_mm": vec(row, "desired_mm"),
        "velocity_mm_s": vec(row, "velocity_mm_s"),
        "tracking_error_mm": vec(row, "tracking_error_mm"),
        "sync_error_mm": vec(row, "sync_error_mm"),
        "command_v": vec(row, "command_v"),
        "controller": status["controller"],
        "hal": svc.cfg.hal.kind,
        "fault": status["fault"],
        "queue": status["queue"],
        "queue_length": status.get("queue_length", len(status["queue"])),
        "running_move": status["running"],
        "peak_following_error_mm": status["peak_following_error_mm"],
        "loop": svc.loop_stats(),
        **({"bus": svc.bus_stats(status)} if svc.cfg.hal.kind == "canopen" else {}),
        "storage": svc.storage_status(),
    }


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
