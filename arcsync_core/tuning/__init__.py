"""Tuning campaigns' numerics: the objective over a run's metrics, the evaluation seeds, the
Pareto front.  Pure numpy over :class:`arcsync_core.metrics.RunMetrics`: no I/O, no clock, no
optimiser (the campaign itself, Optuna and Dask, lives in ``server.tuning``).

Modules: ``objective`` (one plant family's score and the campaign's aggregate), ``seeds`` (the
seeds of candidate ``i`` and of the held-out check, from the campaign seed), ``pareto`` (the
non-dominated points of tracking against sync error).
"""

from arcsync_core.tuning.objective import (
    Aggregate,
    FamilyScore,
    ObjectiveWeights,
    aggregate_score,
    family_score,
)
from arcsync_core.tuning.pareto import pareto_front
from arcsync_core.tuning.seeds import candidate_seeds, holdout_seeds

__all__ = [
    "Aggregate",
    "FamilyScore",
    "ObjectiveWeights",
    "aggregate_score",
    "candidate_seeds",
    "family_score",
    "holdout_seeds",
    "pareto_front",
]
