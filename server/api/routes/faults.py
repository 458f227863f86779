"""Fault injection into the sim HAL (or the emulated CANopen drives): included only where the
config enables it (``sim.fault_endpoint``), so on a real machine the path does not exist."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.api.deps import Actor, Svc
from server.service.requests import FaultInject

router = APIRouter()


@router.post("/api/sim/faults")
def inject_fault(body: FaultInject, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.inject_fault(body, actor)
