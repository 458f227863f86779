"""Can the plant follow a move?  The feed-forward a move needs on the worst plant believed possible.

On the model θ1 ẍ + θ2 ẋ + d = v (arc-math.md) an axis following x_d(t) exactly needs the command
θ1 ẍ_d + θ2 ẋ_d + d.  For the worst plant of a box (θ1max, θ2max, |d|max) the largest command over
the move is max_t (θ1max |ẍ_d(t)| + θ2max |ẋ_d(t)|) + |d|max per axis.  A move whose peak needs more
than the command limit cannot be followed by that plant; one that needs more than a share of it
leaves no room for feedback.  Every profile is x_d = start + span · s(t/T), so with the shape's
s' and s'' sampled once the peak and the shortest duration that passes are closed-form per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from arcsync_core.trajectory import Move, Shape

FloatArray = NDArray[np.float64]
GRID_POINTS = 2001
"""Samples of τ ∈ [0, 1] on which a shape's |s'| and |s''| are taken, plus its segment ends."""


@dataclass(frozen=True)
class WorstPlant:
    """Per-axis worst-case parameters, each shape (3,): θ1max [V·s²/mm], θ2max [V·s/mm], |d|max [V]."""

    theta1_v_s2_mm: FloatArray
    theta2_v_s_mm: FloatArray
    friction_v: FloatArray

    def __post_init__(self) -> None:
        for name in ("theta1_v_s2_mm", "theta2_v_s_mm", "friction_v"):
            arr = np.asarray(getattr(self, name), dtype=np.float64).reshape(3)
            if not (np.all(np.isfinite(arr)) and np.all(arr >= 0)):
                raise ParameterError(f"worst plant {name}: {arr.tolist()} must be finite and >= 0")
            object.__setattr__(self, name, arr)


def worst_plant(theta_max: object, theta_min: object, theta_nominal: object, nominal_margin: float) -> WorstPlant:
    """The worst plant believed possible: the box's upper corner, capped at ``nominal_margin`` ×
    the nominal (initial, or identified) θ1 and θ2; friction |d| is the box's.

    The cap exists because a prior box is deliberately wide (the reference's 0.4-2.5 × nominal):
    its corner would refuse moves that every plant drawn for it follows.  After identification the
    box is narrow and is itself the bound.  ``theta_*``: (3, 3), axis × (θ1, θ2, d).
    """
    hi = np.asarray(theta_max, dtype=np.float64).reshape(3, 3)
    lo = np.asarray(theta_min, dtype=np.float64).reshape(3, 3)
    nominal = np.asarray(theta_nominal, dtype=np.float64).reshape(3, 3)
    if not (np.isfinite(nominal_margin) and nominal_margin >= 1.0):
        raise ParameterError(f"nominal_margin: {nominal_margin} must be finite and >= 1")
    capped = np.minimum(hi[:, :2], nominal_margin * nominal[:, :2])
    friction = np.maximum(np.abs(hi[:, 2]), np.abs(lo[:, 2]))
    return WorstPlant(capped[:, 0].copy(), capped[:, 1].copy(), friction)


def _shape_samples(shape: Shape) -> tuple[FloatArray, FloatArray]:
    """|s'(τ)| and |s''(τ)| on the grid plus the segment ends (where piecewise peaks sit)."""
    tau = np.linspace(0.0, 1.0, GRID_POINTS)
    if shape.breaks:
        ends = np.asarray(shape.breaks, dtype=np.float64)
        # Just inside each segment end: s'' jumps there, and its one-sided values are the peaks.
        tau = np.concatenate((tau, np.clip(ends - 1e-12, 0.0, 1.0), np.clip(ends + 1e-12, 0.0, 1.0)))
    _, ds, dds = shape.evaluate(tau)
    return np.abs(ds), np.abs(dds)


def feedforward_peak_v(move: Move, plant: WorstPlant) -> FloatArray:
    """The peak command [V] per axis, shape (3,), that ``plant`` needs to follow ``move`` exactly."""
    sv, sa = _shape_samples(move.shape)
    span = np.abs(move.target_mm - move.start_mm)
    b = (plant.theta2_v_s_mm * span / move.duration_s)[None, :] * sv[:, None]
    c = (plant.theta1_v_s2_mm * span / move.duration_s**2)[None, :] * sa[:, None]
    peak: FloatArray = np.max(b + c, axis=0) + plant.friction_v
    return peak


def shortest_duration_s(move: Move, plant: WorstPlant, budget_v: FloatArray) -> float:
    """The shortest duration [s] of ``move``'s shape and span whose peak stays within ``budget_v``
    (3,) [V] on every axis; ``inf`` when friction alone exceeds the budget on a moving axis.

    Per sample: θ2|span||s'|/T + θ1|span||s''|/T² + |d| ≤ budget is a quadratic in 1/T.
    """
    sv, sa = _shape_samples(move.shape)
    span = np.abs(move.target_mm - move.start_mm)
    room = np.asarray(budget_v, dtype=np.float64).reshape(3) - plant.friction_v
    longest = 0.0
    for axis in range(3):
        if span[axis] == 0.0:
            continue
        if not room[axis] > 0.0:
            return float("inf")
        b = plant.theta2_v_s_mm[axis] * span[axis] * sv
        c = plant.theta1_v_s2_mm[axis] * span[axis] * sa
        # room·T² - b·T - c = 0, the positive root.
        t = (b + np.sqrt(b * b + 4.0 * room[axis] * c)) / (2.0 * room[axis])
        longest = max(longest, float(np.max(t)))
    return longest
