"""The configuration in force: save it to a new YAML file beside the start-up config."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.api.deps import Actor, Svc
from server.service.requests import ConfigSave

router = APIRouter()


@router.post("/api/config/save", summary="write the gains, limits and estimator in force to a new YAML file")
def save_config(svc: Svc, actor: Actor, body: ConfigSave | None = None) -> dict[str, Any]:
    return svc.save_config(body or ConfigSave(), actor=actor)
