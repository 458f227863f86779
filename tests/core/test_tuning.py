"""The tuning numerics: a family's score against the figures computed by hand, the aggregate,
the Pareto front against brute force, the seeds' independence of anything but (seed, index)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arcsync_core.errors import ParameterError
from arcsync_core.metrics import RunMetrics
from arcsync_core.tuning import (
    Aggregate,
    ObjectiveWeights,
    aggregate_score,
    candidate_seeds,
    family_score,
    holdout_seeds,
    pareto_front,
)
from arcsync_core.tuning.objective import FAILED_SCORE


def metrics(tracking: np.ndarray, sync: np.ndarray, saturation: np.ndarray, est: tuple | None = None) -> RunMetrics:
    n = tracking.shape[0]
    zeros = np.zeros((n, 3))
    lo, hi = est if est is not None else (None, None)
    return RunMetrics(tracking, sync, zeros, zeros, zeros, zeros, zeros + 1.0, zeros, saturation, lo, hi, None, 1600)


def test_family_score_is_the_weighted_quantile_max_and_penalties() -> None:
    rng = np.random.default_rng(3)
    tracking = rng.uniform(0.01, 0.05, (20, 3))
    sync = rng.uniform(0.005, 0.02, (20, 3))
    saturation = np.full((20, 3), 0.01)
    w = ObjectiveWeights(
        quantile=0.9,
        tracking_quantile=2.0,
        tracking_max=1.0,
        sync_quantile=0.5,
        sync_max=3.0,
        saturation_mm=0.2,
        at_bound_mm=0.0,
    )
    got = family_score(metrics(tracking, sync, saturation), w)
    per_trial_t, per_trial_s = tracking.max(axis=1), sync.max(axis=1)
    expect = (
        2.0 * np.quantile(per_trial_t, 0.9)
        + 1.0 * per_trial_t.max()
        + 0.5 * np.quantile(per_trial_s, 0.9)
        + 3.0 * per_trial_s.max()
        + 0.2 * 0.01
    )
    assert got.score == pytest.approx(expect, rel=1e-12)
    assert got.tracking_max_mm == per_trial_t.max()
    assert family_score(metrics(tracking, sync, saturation), w, baseline=2.0).score == pytest.approx(expect / 2.0)


def test_estimates_at_a_bound_are_penalised_by_their_share() -> None:
    theta_min, theta_max = np.zeros((3, 3)), np.ones((3, 3))
    lo = np.full((2, 3, 3), 0.2)
    hi = np.full((2, 3, 3), 0.8)
    hi[0, 1, 2] = 1.0  # one of 18 (trial, axis, parameter) reached its upper bound
    lo[1, 0, 0] = 0.0  # and one its lower bound
    w = ObjectiveWeights(saturation_mm=0.0, at_bound_mm=1.0)
    m = metrics(np.full((2, 3), 0.01), np.full((2, 3), 0.01), np.zeros((2, 3)), (lo, hi))
    free = family_score(m, w).score
    scored = family_score(m, w, box=(theta_min, theta_max))
    assert scored.at_bound_share == pytest.approx(2 / 18)
    assert scored.score == pytest.approx(free + 2 / 18)


def test_a_non_finite_run_gets_the_failed_score() -> None:
    tracking = np.full((4, 3), 0.01)
    tracking[2, 1] = np.nan
    got = family_score(metrics(tracking, np.full((4, 3), 0.01), np.zeros((4, 3))), ObjectiveWeights())
    assert not got.finite and got.score == FAILED_SCORE


def test_aggregate_is_weighted_mean_plus_worst() -> None:
    got = aggregate_score([1.0, 3.0], [1.0, 3.0], Aggregate(mean=0.5, worst=2.0))
    assert got == pytest.approx(0.5 * (1 + 9) / 4 + 2.0 * 9)
    # excess charges only what a family loses beyond 1 (the baseline), by its weight.
    got = aggregate_score([0.5, 1.2, 0.9], [4.0, 1.0, 2.0], Aggregate(mean=1.0, worst=0.0, excess=10.0))
    assert got == pytest.approx((2.0 + 1.2 + 1.8) / 7 + 10.0 * 0.2)


@pytest.mark.parametrize(
    ("make", "where"),
    [
        (lambda: ObjectiveWeights(quantile=0.0), "objective.quantile"),
        (lambda: ObjectiveWeights(quantile=math.nan), "objective.quantile"),
        (lambda: ObjectiveWeights(sync_max=-1.0), "objective.sync_max"),
        (lambda: ObjectiveWeights(tracking_quantile=0, tracking_max=0, sync_quantile=0, sync_max=0), "objective"),
        (lambda: Aggregate(mean=0.0, worst=0.0), "objective.aggregate"),
        (lambda: Aggregate(excess=-1.0), "objective.aggregate.excess"),
        (lambda: Aggregate(worst=math.inf), "objective.aggregate.worst"),
    ],
)
def test_bad_weights_are_refused_naming_the_field(make: object, where: str) -> None:
    with pytest.raises(ParameterError, match=f"^{where}"):
        make()  # type: ignore[operator]


def test_pareto_front_matches_brute_force() -> None:
    rng = np.random.default_rng(11)
    t = rng.uniform(0, 1, 200)
    s = rng.uniform(0, 1, 200)
    t[5] = np.nan
    front = set(pareto_front(t, s).tolist())
    for i in range(200):
        if not (np.isfinite(t[i]) and np.isfinite(s[i])):
            assert i not in front
            continue
        dominated = any(
            t[j] <= t[i] and s[j] <= s[i] and (t[j] < t[i] or s[j] < s[i])
            for j in range(200)
            if j != i and np.isfinite(t[j])
        )
        assert (i in front) == (not dominated), i


def test_seeds_depend_on_seed_and_index_only_and_holdout_is_disjoint() -> None:
    assert candidate_seeds(7, 3, 4) == candidate_seeds(7, 3, 4)
    assert candidate_seeds(7, 3, 4) != candidate_seeds(7, 4, 4)
    assert candidate_seeds(7, 3, 4) != candidate_seeds(8, 3, 4)
    searched = {s for i in range(500) for s in candidate_seeds(7, i, 4)}
    assert not searched & set(holdout_seeds(7, 4))
    with pytest.raises(ParameterError, match="candidate index"):
        candidate_seeds(7, -1, 4)
