"""One evaluation of a campaign, as a Dask worker runs it: a gain point over every plant family.

Everything a task carries is plain data (the families' validated config mappings, the point,
the seeds), so that any worker of any cluster can run it with nothing but this package.  Each
family's simulation runs on one thread (``workers=1``): the worker process is the unit of
parallelism, never a thread pool inside it.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from typing import Any

import numpy as np

from arcsync_core.controllers import AdaptiveController, AnyController, ControllerKind
from arcsync_core.errors import ArcsyncError
from arcsync_core.metrics import RunMetrics
from arcsync_core.simulate import simulate
from arcsync_core.tuning import Aggregate, FamilyScore, ObjectiveWeights, aggregate_score, family_score
from arcsync_core.tuning.objective import FAILED_SCORE
from server.config import parse_config
from server.config.building import controller, scenario
from server.tuning.gains import apply_point
from server.tuning.lagged import simulate_lagged


@dataclass(frozen=True)
class FamilyRun:
    """A family as a task carries it: its name, config mapping, trials, weight and lag [cycles]."""

    name: str
    config: dict[str, Any]
    trials: int
    weight: float
    command_lag_cycles: int


@dataclass(frozen=True)
class EvalTask:
    """Candidate ``index``'s point (gain name → value) on ``families``, one seed per family."""

    campaign_id: int
    index: int
    point: dict[str, float]
    seeds: tuple[int, ...]
    families: tuple[FamilyRun, ...]
    weights: ObjectiveWeights
    aggregate: Aggregate
    relative_to_pid: bool


def run_family(family: FamilyRun, point: dict[str, float] | None, kind: ControllerKind, seed: int) -> RunMetrics | None:
    """``kind`` on ``family`` with ``point``'s gains (None: the config's own), seed ``seed``; the
    metrics, or None when the run went non-finite.  The PID baseline runs the config as it is
    (its estimator too: a point's observer bandwidth must not move the baseline)."""
    data = family.config if point is None else apply_point(family.config, point)
    cfg = parse_config(data, family.name)
    sc = scenario(cfg)
    ctrl: AnyController = controller(cfg, kind)
    if family.command_lag_cycles:
        arc = controller(cfg, "arc")
        assert isinstance(arc, AdaptiveController)
        metrics, ok = simulate_lagged(sc, ctrl, arc.theta0, family.trials, seed)
    else:
        result = simulate(sc, ctrl, family.trials, seed, record_trials=0, workers=1)
        metrics, ok = result.metrics, result.success
    return metrics if ok else None


def box_of(family: FamilyRun, point: dict[str, float] | None) -> tuple[Any, Any]:
    """ARC's estimate box on ``family`` ((3, 3) min, max)."""
    cfg = parse_config(family.config if point is None else apply_point(family.config, point), family.name)
    arc = controller(cfg, "arc")
    assert isinstance(arc, AdaptiveController)
    return arc.theta_min, arc.theta_max


def score_of(metrics: RunMetrics | None, weights: ObjectiveWeights, box: tuple[Any, Any] | None) -> FamilyScore:
    if metrics is None:
        nan = float("nan")
        return FamilyScore(nan, nan, nan, nan, nan, 0.0, False, False, FAILED_SCORE)
    return family_score(metrics, weights, box)


def evaluate(task: EvalTask) -> dict[str, Any]:
    """Run candidate ``task.index``: ARC with the point on every family (and, relative, PID on the
    same draws); its value, the per-family figures and where it ran."""
    families: list[dict[str, Any]] = []
    scores: list[float] = []
    for family, seed in zip(task.families, task.seeds, strict=True):
        try:
            arc = score_of(run_family(family, task.point, "arc", seed), task.weights, box_of(family, task.point))
        except ArcsyncError as exc:  # a point the config refuses: the worst rank, and why
            families.append({"name": family.name, "error": str(exc)})
            scores.append(FAILED_SCORE)
            continue
        entry: dict[str, Any] = {"name": family.name, "seed": seed, "arc": arc.as_dict()}
        score = arc.score
        if task.relative_to_pid:
            pid = score_of(run_family(family, None, "pid", seed), task.weights, None)
            entry["pid"] = pid.as_dict()
            score = arc.score / pid.score if arc.finite and pid.finite and pid.score > 0 else FAILED_SCORE
        entry["score"] = min(score, FAILED_SCORE)
        families.append(entry)
        scores.append(entry["score"])
    value = aggregate_score(scores, [f.weight for f in task.families], task.aggregate)
    tracking = [f["arc"]["tracking_max_mm"] for f in families if "arc" in f]
    sync = [f["arc"]["sync_max_mm"] for f in families if "arc" in f]
    return {
        "campaign_id": task.campaign_id,
        "index": task.index,
        "point": task.point,
        "value": min(value, FAILED_SCORE) if np.isfinite(value) else FAILED_SCORE,
        "tracking_mm": float(np.max(tracking)) if len(tracking) == len(families) else float("nan"),
        "sync_mm": float(np.max(sync)) if len(sync) == len(families) else float("nan"),
        "families": families,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


def holdout_family(
    family: FamilyRun, point: dict[str, float] | None, kind: ControllerKind, seed: int
) -> dict[str, Any]:
    """The held-out figures of ``kind`` on ``family`` (point None: the config's gains): the run's
    summary (mm, V, shares) and its at-bound share; ``finite`` false when it went non-finite."""
    metrics = run_family(family, point, kind, seed)
    out: dict[str, Any] = {"family": family.name, "controller": kind, "trials": family.trials, "seed": seed}
    if metrics is None:
        out["finite"] = False
        return out
    summary = metrics.summary()
    summary.pop("per_axis")
    out.update(summary)
    out["finite"] = True
    return out
