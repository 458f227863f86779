"""Gains and the controller: read and patch gains, switch the active controller, read the estimates."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.api.deps import Actor, Svc
from server.api.rows import estimates
from server.api.schemas import ControllerPut
from server.service.requests import ControllerName, GainsPatch

router = APIRouter()


@router.get("/api/gains")
def get_gains(svc: Svc, controller: ControllerName | None = None) -> dict[str, Any]:
    return svc.gains(controller)


@router.patch("/api/gains")
def patch_gains(body: GainsPatch, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.patch_gains(body, actor=actor)


@router.put("/api/controller")
def put_controller(body: ControllerPut, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.set_controller(body.controller, actor=actor)


@router.get("/api/estimates")
def get_estimates(svc: Svc) -> dict[str, Any]:
    row = svc.latest()
    gains = svc.gains()
    out: dict[str, Any] = {
        "controller": gains["controller"],
        "parameters": ["theta1", "theta2", "d"],
        "estimates": estimates(row),
    }
    if "theta_min" in gains["gains"]:
        out["theta_min"] = gains["gains"]["theta_min"]
        out["theta_max"] = gains["gains"]["theta_max"]
    return out
