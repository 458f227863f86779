"""The tuning benchmark: one campaign on a local cluster of 1 worker, then the same on 2.

Same config, space, budget, trials and seed; the figures are the search's wall time on each (the
cluster's start-up and the held-out check left out: they do not scale with the budget), the
speed-up, and whether both found the same best point (they must: generations of a fixed size,
told in index order, seeds from the campaign seed and the index).  Targets: speed-up >= 1.7 with
200 evaluations, same best point.  A run that did not finish gives no figure, and a missing
figure fails the verdict.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Any

from server.tuning.campaign import CampaignRequest, search
from server.tuning.campaign import best_of as best_evaluation
from server.tuning.cluster import dask_client
from server.tuning.space import load_space
from server.tuning.store import TuningStore

WORKER_COUNTS = (1, 2)
TARGET_SPEEDUP = 1.7
DEFAULT_BUDGET = 200
DEFAULT_TRIALS = 20


def run_tune_bench(
    config: Path, space_path: Path, budget: int = DEFAULT_BUDGET, trials: int = DEFAULT_TRIALS, seed: int = 0
) -> dict[str, Any]:
    """The campaign on each of :data:`WORKER_COUNTS` workers; figures and the verdict."""
    space = load_space(space_path, config)
    request = CampaignRequest(config, space, budget, trials, seed, holdout=False)
    figures: dict[str, Any] = {
        "config": str(config),
        "space": str(space_path),
        "budget": budget,
        "trials": trials,
        "seed": seed,
        "generation": space.generation,
        "runs": {},
    }
    with tempfile.TemporaryDirectory(prefix="arcsync-bench-tune-") as tmp:
        for workers in WORKER_COUNTS:
            store = TuningStore(Path(tmp) / f"tuning-{workers}.sqlite3")
            try:
                with dask_client(workers, None) as client:
                    client.wait_for_workers(workers)
                    campaign_id = store.create(str(config), str(space_path), seed, budget, trials, f"local:{workers}")
                    t0 = time.perf_counter()
                    results = search(client, request, store, campaign_id)
                    seconds = time.perf_counter() - t0
                best = best_evaluation(results)
                figures["runs"][str(workers)] = {
                    "workers": workers,
                    "seconds": seconds,
                    "evaluated": len(results),
                    "evaluations_per_s": len(results) / seconds,
                    "best_index": best["index"],
                    "best_value": best["value"],
                    "best_point": best["point"],
                    "workers_used": len({e["worker"] for e in results.values()}),
                }
            finally:
                store.close()
    figures.update(tune_verdict(figures["runs"], budget))
    return figures


def tune_verdict(runs: dict[str, Any], budget: int) -> dict[str, Any]:
    """Speed-up, same best point and the verdict from the runs by worker count; a missing run, or
    one that did not evaluate the whole budget, gives no speed-up (NaN) and fails."""
    one, two = (runs.get(str(w)) for w in WORKER_COUNTS)
    complete = bool(one and two and one.get("evaluated") == budget and two.get("evaluated") == budget)
    speedup = one["seconds"] / two["seconds"] if complete and one and two and two["seconds"] > 0 else math.nan
    same = bool(complete and one and two and one["best_point"] == two["best_point"])
    meets = {"speedup": bool(speedup >= TARGET_SPEEDUP), "same_best": same, "complete": complete}
    return {"speedup": speedup, "same_best": same, "meets": meets, "passed": all(meets.values())}


def format_tune_bench(figures: dict[str, Any]) -> str:
    lines = [
        f"tuning campaign: {figures['budget']} evaluations of {figures['trials']} trials per family, generations "
        f"of {figures['generation']}, seed {figures['seed']}, {figures['space']} on {figures['config']}",
        "workers   search [s]   evaluations/s   best (index, value)",
    ]
    for run in figures["runs"].values():
        lines.append(
            f"{run['workers']:>7}   {run['seconds']:10.2f}   {run['evaluations_per_s']:13.2f}   "
            f"{run['best_index']}, {run['best_value']:.5f}"
        )
    m = figures["meets"]
    lines.append(
        f"speed-up 2 / 1 workers: {figures['speedup']:.2f} (target >= {TARGET_SPEEDUP}) {m['speedup']}; "
        f"same best point: {figures['same_best']}; complete: {m['complete']}"
    )
    lines.append(f"passed: {figures['passed']}")
    return "\n".join(lines)
