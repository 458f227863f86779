"""Batch experiments: start one (202), read its progress and report."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.api.deps import Actor, Svc
from server.api.schemas import Id
from server.service.requests import ExperimentCreate

router = APIRouter()


@router.post("/api/experiments", status_code=202)
def post_experiment(body: ExperimentCreate, svc: Svc, actor: Actor) -> dict[str, Any]:
    return svc.start_experiment(body, actor)


@router.get("/api/experiments/{exp_id}")
def get_experiment(exp_id: Id, svc: Svc) -> dict[str, Any]:
    return svc.experiments.require(exp_id).public()
