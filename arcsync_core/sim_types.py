"""What a simulation is given and what it returns: :class:`Scenario`, :class:`Traces`,
:class:`SimResult` (shared by the stepped and the compiled closed loop)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from arcsync_core.estimators import VelocityEstimator
from arcsync_core.metrics import RunMetrics
from arcsync_core.plant import PlantParams, PlantTruth, draw_plants
from arcsync_core.trajectory import Move, MoveSequence

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Scenario:
    """A plant, a reference, a sample period and how long to watch."""

    plant: PlantParams
    trajectory: Move | MoveSequence
    sample_period_s: float = 1e-3
    observe_s: float = 1.6
    estimator: VelocityEstimator = field(default_factory=VelocityEstimator)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sample_period_s) and 0 < self.sample_period_s <= 1.0):
            raise ParameterError(f"sample_period_s: {self.sample_period_s} must be in (0, 1]")
        if not (math.isfinite(self.observe_s) and self.observe_s > 0):
            raise ParameterError(f"observe_s: {self.observe_s} must be finite and > 0")

    @property
    def n_samples(self) -> int:
        return round(self.observe_s / self.sample_period_s)


@dataclass(frozen=True)
class Traces:
    """Full-rate traces of the recorded trials: R trials, K samples.

    ``time_s`` (K,); ``desired_mm`` (K, 3); the rest (R, K, 3), estimates (R, K, 3, 3).
    """

    time_s: FloatArray
    desired_mm: FloatArray
    measured_mm: FloatArray
    true_position_mm: FloatArray
    velocity_estimate_mm_s: FloatArray
    tracking_error_mm: FloatArray
    sync_error_mm: FloatArray
    command_v: FloatArray
    estimates: FloatArray | None


@dataclass(frozen=True)
class SimResult:
    """What :func:`simulate` returns: metrics, traces of the recorded trials, and the draws."""

    controller: str
    n_trials: int
    seed: int
    metrics: RunMetrics
    traces: Traces
    truth: PlantTruth
    success: bool
    message: str


def trial_draws(
    scenario: Scenario, n_trials: int, seed: int, truth: PlantTruth | None
) -> tuple[PlantTruth, np.random.Generator]:
    """What a run of ``n_trials`` from ``seed`` faces: the plants (``truth``, or drawn from
    ``default_rng(seed)``) and the encoder-noise stream ``default_rng([seed, 1])``; checked."""
    if n_trials < 1:
        raise ParameterError(f"trials: {n_trials} must be >= 1")
    if seed < 0:
        raise ParameterError(f"seed: {seed} must be >= 0")
    if truth is None:
        truth = draw_plants(scenario.plant, n_trials, np.random.default_rng(seed))
    elif truth.n_trials != n_trials:
        raise ParameterError(f"truth: has {truth.n_trials} trials, expected {n_trials}")
    return truth, np.random.default_rng([seed, 1])
