"""What a campaign minimises: per plant family a weighted high quantile and maximum of the
tracking and sync errors with penalties for saturation and for estimates at their box's
bounds; over families, a weighted mean and the worst family.

A family's score is in mm (the penalties are weighted in mm per unit share).  ``relative``
divides it by a baseline's score on the same draws (the PID baseline, run on the same seeds):
a score below 1 then beats the baseline, and families whose errors differ tenfold weigh alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from arcsync_core.metrics import RunMetrics

FloatArray = NDArray[np.float64]

FAILED_SCORE = 1e3
"""The score of a run that went non-finite: far worse than any run that stayed bounded, but
finite, so that the optimiser can rank it."""
BOUND_TOLERANCE = 1e-3
"""An estimate is at its bound when within this share of its box's width of it [-]."""


@dataclass(frozen=True)
class ObjectiveWeights:
    """Weights of one family's score: ``quantile`` in (0, 1] of the per-trial maxima; the
    quantile's and the maximum's weights for tracking and sync [-]; the penalties per unit share
    [mm]: of saturated samples (mean over trials and axes), and of estimates that reached a
    bound of their box (share of trial × axis × parameter)."""

    quantile: float = 0.95
    tracking_quantile: float = 1.0
    tracking_max: float = 1.0
    sync_quantile: float = 1.0
    sync_max: float = 1.0
    saturation_mm: float = 1.0
    at_bound_mm: float = 0.1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.quantile) and 0.0 < self.quantile <= 1.0):
            raise ParameterError(f"objective.quantile: {self.quantile} must be in (0, 1]")
        for name in ("tracking_quantile", "tracking_max", "sync_quantile", "sync_max", "saturation_mm", "at_bound_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f"objective.{name}: {value} must be finite and >= 0")
        if self.tracking_quantile + self.tracking_max + self.sync_quantile + self.sync_max == 0.0:
            raise ParameterError("objective: the tracking and sync weights are all 0; nothing would be minimised")


@dataclass(frozen=True)
class Aggregate:
    """How family scores combine: ``mean`` × their weighted mean + ``worst`` × the largest
    weighted score + ``excess`` × Σ wᵢ max(0, sᵢ − 1) [-] (each >= 0, not all 0).

    ``excess`` is for relative scores: it charges only what a family loses to the baseline, so
    that a campaign can push one family (by its weight in the mean) while every other only has to
    stay no worse than PID."""

    mean: float = 1.0
    worst: float = 1.0
    excess: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mean", "worst", "excess"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f"objective.aggregate.{name}: {value} must be finite and >= 0")
        if self.mean + self.worst + self.excess == 0.0:
            raise ParameterError("objective.aggregate: mean, worst and excess are all 0")


@dataclass(frozen=True)
class FamilyScore:
    """One family's figures [mm, shares] and its score (mm; relative: -)."""

    tracking_quantile_mm: float
    tracking_max_mm: float
    sync_quantile_mm: float
    sync_max_mm: float
    saturation_share: float
    at_bound_share: float
    estimates_in_bounds: bool
    finite: bool
    score: float

    def as_dict(self) -> dict[str, float | bool]:
        return {
            "tracking_quantile_mm": self.tracking_quantile_mm,
            "tracking_max_mm": self.tracking_max_mm,
            "sync_quantile_mm": self.sync_quantile_mm,
            "sync_max_mm": self.sync_max_mm,
            "saturation_share": self.saturation_share,
            "at_bound_share": self.at_bound_share,
            "estimates_in_bounds": self.estimates_in_bounds,
            "finite": self.finite,
            "score": self.score,
        }


def at_bound_share(metrics: RunMetrics, theta_min: FloatArray, theta_max: FloatArray) -> float:
    """The share of (trial, axis, parameter) whose estimate came within :data:`BOUND_TOLERANCE`
    of its box's width of a bound; ``theta_min``, ``theta_max``: (3 axes, 3 parameters). 0 for a
    controller without estimates."""
    if metrics.estimate_min is None or metrics.estimate_max is None:
        return 0.0
    tol = BOUND_TOLERANCE * (theta_max - theta_min)
    hit = (metrics.estimate_min <= theta_min + tol) | (metrics.estimate_max >= theta_max - tol)
    return float(np.mean(hit))


def family_score(
    metrics: RunMetrics,
    weights: ObjectiveWeights,
    box: tuple[FloatArray, FloatArray] | None = None,
    baseline: float | None = None,
) -> FamilyScore:
    """Score one family's run: per-trial maxima over axes of max |e| and |es| [mm], their
    ``weights.quantile`` and maximum over trials, the penalties; divided by ``baseline`` (a score
    of the same family, > 0) when given.  ``box``: (θ min, θ max), (3, 3) each, for the at-bound
    penalty (None: no penalty)."""
    tracking = np.max(metrics.max_tracking_error_mm, axis=1)
    sync = np.max(metrics.max_sync_error_mm, axis=1)
    finite = metrics.finite and bool(np.all(np.isfinite(metrics.saturation_fraction)))
    in_bounds = True if metrics.estimates_in_bounds is None else bool(np.all(metrics.estimates_in_bounds))
    bound_share = 0.0 if box is None else at_bound_share(metrics, box[0], box[1])
    if not finite:
        nan = math.nan
        return FamilyScore(nan, nan, nan, nan, nan, bound_share, in_bounds, False, FAILED_SCORE)
    tq = float(np.quantile(tracking, weights.quantile))
    sq = float(np.quantile(sync, weights.quantile))
    tm, sm = float(np.max(tracking)), float(np.max(sync))
    sat = float(np.mean(metrics.saturation_fraction))
    score = (
        weights.tracking_quantile * tq
        + weights.tracking_max * tm
        + weights.sync_quantile * sq
        + weights.sync_max * sm
        + weights.saturation_mm * sat
        + weights.at_bound_mm * bound_share
    )
    if baseline is not None:
        if not (math.isfinite(baseline) and baseline > 0.0):
            raise ParameterError(f"baseline score: {baseline} must be finite and > 0")
        score /= baseline
    return FamilyScore(tq, tm, sq, sm, sat, bound_share, in_bounds, True, min(score, FAILED_SCORE))


def aggregate_score(scores: list[float], family_weights: list[float], how: Aggregate) -> float:
    """The campaign's objective over families: ``how.mean`` × Σ wᵢ sᵢ / Σ wᵢ + ``how.worst`` ×
    max wᵢ sᵢ + ``how.excess`` × Σ wᵢ max(0, sᵢ − 1); ``scores``, ``family_weights``: one per
    family (weights > 0)."""
    if not scores or len(scores) != len(family_weights):
        raise ParameterError(f"aggregate: {len(scores)} scores for {len(family_weights)} family weights")
    w = np.asarray(family_weights, dtype=np.float64)
    s = np.asarray(scores, dtype=np.float64)
    if not np.all(np.isfinite(w) & (w > 0)):
        raise ParameterError(f"family weights: {family_weights} must be finite and > 0")
    weighted = w * s
    excess = np.sum(w * np.maximum(0.0, s - 1.0))
    return float(how.mean * np.sum(weighted) / np.sum(w) + how.worst * np.max(weighted) + how.excess * excess)
