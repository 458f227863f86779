"""A tuning campaign: Optuna proposes, Dask evaluates, SQLite records, the best point is checked
on held-out seeds against the config's gains and PID.

Determinism on 1 or N workers: candidates are asked in generations of a fixed size (the space's
``generation``, not the worker count), a whole generation is evaluated, and the results are told
to the optimiser in index order; each candidate's seeds derive from the campaign seed and its
index alone.  What the optimiser sees is then the same whatever ran where and finished when, and
so is the best point.  Candidate 0 is the config's own gains when they are a point of the space,
then the space's ``start_points`` (an earlier campaign's best, say), then what the optimiser asks.
"""

from __future__ import annotations

import math
import secrets
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from distributed import Client, as_completed

from arcsync_core.errors import ArcsyncError
from arcsync_core.tuning import candidate_seeds, holdout_seeds
from server.tuning.evaluate import EvalTask, FamilyRun, evaluate, holdout_family
from server.tuning.figure import write_pareto
from server.tuning.gains import point_of_config
from server.tuning.space import TuneSpace
from server.tuning.store import TuningStore

Progress = Callable[[int, int], None]
"""Called with (evaluations recorded, budget) after each result."""
SIGNIFICANT_DIGITS = 4
"""The best point is rounded to this many significant digits before its held-out check: the
numbers checked are the numbers written into a config."""


class CampaignError(ArcsyncError):
    """A campaign could not complete (an evaluation failed on every attempt, the cluster went away)."""


@dataclass(frozen=True)
class CampaignRequest:
    """What ``arcsync tune`` (or ``POST /api/tuning``) asks for; validated before it gets here."""

    config_path: Path
    space: TuneSpace
    budget: int
    trials: int
    seed: int
    holdout: bool = True
    figure_dir: Path | None = None


def family_runs(space: TuneSpace, trials: int, holdout: bool = False) -> tuple[FamilyRun, ...]:
    """The space's families as tasks carry them, with their trial counts (search or held-out)."""
    out = []
    for f in space.families:
        n = (f.holdout_trials or space.holdout_trials) if holdout else (f.trials or trials)
        out.append(FamilyRun(f.name, f.config, n, f.weight, f.command_lag_cycles))
    return tuple(out)


def round_point(point: dict[str, float]) -> dict[str, float]:
    return {k: float(f"{v:.{SIGNIFICANT_DIGITS}g}") for k, v in point.items()}


def _sampler(space: TuneSpace, seed: int) -> optuna.samplers.BaseSampler:
    if space.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    # The first generation explores at random; TPE models the rest.
    return optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=max(space.generation, 10))


def baseline_point(space: TuneSpace) -> dict[str, float] | None:
    """The config's own gains as a point of the space (the first family's config), or None."""
    point = point_of_config(space.families[0].config, space.gain_names)
    if point is None:
        return None
    for g in space.gains:
        if not g.low <= point[g.name] <= g.high:
            return None
    return point


def _gather(client: Client, futures: list[Any], store: TuningStore, progress: Progress | None, budget: int) -> None:
    """Record each result as it arrives (once: the store ignores a repeat)."""
    for future in as_completed(futures):
        try:
            result = future.result()
        except Exception as exc:  # a task that failed on every worker Dask tried: the campaign stops
            raise CampaignError(f"evaluation {future.key} failed: {type(exc).__name__}: {exc}") from None
        store.record(result)
        if progress is not None:
            progress(store.campaign(result["campaign_id"])["evaluated"], budget)  # type: ignore[index]


def search(
    client: Client, request: CampaignRequest, store: TuningStore, campaign_id: int, progress: Progress | None = None
) -> dict[int, dict[str, Any]]:
    """Run the budget in generations; every evaluation by index."""
    space = request.space
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize", sampler=_sampler(space, request.seed))
    baseline = baseline_point(space)
    if baseline is not None:
        study.enqueue_trial(baseline)
    for point in space.start_points:  # e.g. an earlier campaign's best, to refine from
        study.enqueue_trial(point)
    distributions: dict[str, optuna.distributions.BaseDistribution] = {
        g.name: optuna.distributions.FloatDistribution(g.low, g.high, log=g.log) for g in space.gains
    }
    families = family_runs(space, request.trials)
    token = secrets.token_hex(4)  # task keys unique on a scheduler other clients share
    results: dict[int, dict[str, Any]] = {}
    start = 0
    while start < request.budget:
        n = min(space.generation, request.budget - start)
        trials = [study.ask(distributions) for _ in range(n)]
        futures = []
        for j, trial in enumerate(trials):
            index = start + j
            task = EvalTask(
                campaign_id,
                index,
                {name: float(trial.params[name]) for name in space.gain_names},
                tuple(candidate_seeds(request.seed, index, len(families))),
                families,
                space.weights,
                space.aggregate,
                space.relative_to_pid,
            )
            futures.append(client.submit(evaluate, task, key=f"arcsync-tune-{token}-{index}", pure=False))
        _gather(client, futures, store, progress, request.budget)
        for e in store.evaluations(campaign_id):
            if start <= e["index"] < start + n:
                results[e["index"]] = e
        for j, trial in enumerate(trials):  # index order, whatever order the results came in
            study.tell(trial, results[start + j]["value"])
        start += n
    return results


def best_of(results: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """The lowest value; a tie goes to the lower index."""
    return min(results.values(), key=lambda e: (e["value"], e["index"]))


def holdout_check(client: Client, request: CampaignRequest, point: dict[str, float]) -> dict[str, Any]:
    """The tuned point, the config's gains and PID on every family, held-out seeds and trials."""
    families = family_runs(request.space, request.trials, holdout=True)
    seeds = holdout_seeds(request.seed, len(families))
    searched = {s for i in range(request.budget) for s in candidate_seeds(request.seed, i, len(families))}
    if searched & set(seeds):  # 32-bit seeds: a collision is possible in principle, so it is checked
        raise CampaignError("a held-out seed was also a search seed; run again with another --seed")
    runs = [("tuned", point, "arc"), ("config", None, "arc"), ("pid", None, "pid")]
    futures = {
        (f.name, label): client.submit(holdout_family, f, p, kind, seed, pure=False)
        for f, seed in zip(families, seeds, strict=True)
        for label, p, kind in runs
    }
    figures = {key: fut.result() for key, fut in futures.items()}
    table = []
    for f in families:
        row: dict[str, Any] = {"family": f.name, "trials": f.trials}
        for label, _, _ in runs:
            row[label] = figures[(f.name, label)]
        row["tuned_vs_config_tracking"] = _ratio(row["tuned"], row["config"], "max_tracking_error_mm")
        row["tuned_vs_config_sync"] = _ratio(row["tuned"], row["config"], "max_sync_error_mm")
        row["tuned_no_worse_than_pid"] = bool(
            row["tuned"].get("finite")
            and row["pid"].get("finite")
            and row["tuned"]["max_tracking_error_mm"] <= row["pid"]["max_tracking_error_mm"]
            and row["tuned"]["max_sync_error_mm"] <= row["pid"]["max_sync_error_mm"]
        )
        table.append(row)
    return {"seeds": seeds, "families": table}


def _ratio(a: dict[str, Any], b: dict[str, Any], key: str) -> float:
    if not (a.get("finite") and b.get("finite")) or not b[key]:
        return math.nan
    return float(a[key] / b[key])


def run_campaign(
    client: Client, request: CampaignRequest, store: TuningStore, cluster: str, progress: Progress | None = None
) -> dict[str, Any]:
    """The whole campaign on ``client``; its summary (also stored as the campaign's result)."""
    campaign_id = store.create(
        str(request.config_path), request.space.path, request.seed, request.budget, request.trials, cluster
    )
    try:
        results = search(client, request, store, campaign_id, progress)
        best = best_of(results)
        baseline = baseline_point(request.space)
        point = round_point(best["point"])
        summary: dict[str, Any] = {
            "campaign_id": campaign_id,
            "db": str(store.path),
            "config": str(request.config_path),
            "space": request.space.path,
            "seed": request.seed,
            "budget": request.budget,
            "trials": request.trials,
            "generation": request.space.generation,
            "cluster": cluster,
            "evaluated": len(results),
            "best": {"index": best["index"], "value": best["value"], "point": point, "families": best["families"]},
            "baseline": None if baseline is None else {"index": 0, "value": results[0]["value"], "point": baseline},
            "figure": None,
            "holdout": None,
        }
        if request.figure_dir is not None:
            path = request.figure_dir / f"tuning-{campaign_id}-pareto.png"
            baseline_index = 0 if baseline is not None else None
            summary["figure"] = str(write_pareto(list(results.values()), best["index"], baseline_index, path))
        if request.holdout:
            summary["holdout"] = holdout_check(client, request, point)
    except BaseException as exc:
        store.finish(campaign_id, "failed", None, None, {"error": f"{type(exc).__name__}: {exc}"})
        raise
    store.finish(campaign_id, "done", best["index"], best["value"], summary)
    return summary
