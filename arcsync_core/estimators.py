"""Velocity estimates from quantised encoder positions.

- ``backward``: the paper's backward difference (x_k - x_{k-1})/Ts.  One encoder count at 1 kHz
  is a 15 mm/s step, which the robust term of ARC amplifies.
- ``filtered``: the backward difference through a first-order low-pass of ``cutoff_hz``.
- ``observer``: a second-order tracking observer (a type-2 loop on the position error, as in
  resolver-to-digital converters) of bandwidth ``bandwidth_hz``, optionally fed the desired
  acceleration so that it does not lag while the move accelerates.

Each estimator is a frozen parameter object with ``init`` and a pure ``step``: the caller owns
the state, so the same code serves a batch of trials and the live loop's single trial.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError

FloatArray = NDArray[np.float64]
EstimatorKind = Literal["backward", "filtered", "observer"]
ESTIMATORS: tuple[EstimatorKind, ...] = ("backward", "filtered", "observer")


@dataclass
class EstimatorState:
    """The estimator's memory, shape ``(n, 3)`` each: last position [mm], velocity [mm/s]."""

    position_mm: FloatArray
    velocity_mm_s: FloatArray


@dataclass(frozen=True)
class VelocityEstimator:
    """A velocity estimator of the chosen ``kind``; see the module docstring."""

    kind: EstimatorKind = "observer"
    cutoff_hz: float = 150.0
    bandwidth_hz: float = 60.0
    use_reference_acceleration: bool = True

    def __post_init__(self) -> None:
        if self.kind not in ESTIMATORS:
            raise ParameterError(f"velocity_estimator.kind: {self.kind!r} must be one of {', '.join(ESTIMATORS)}")
        for name in ("cutoff_hz", "bandwidth_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ParameterError(f"velocity_estimator.{name}: {value} must be finite and > 0")

    def init(self, position_mm: FloatArray) -> EstimatorState:
        """A state at rest at the measured ``position_mm`` (shape ``(n, 3)``)."""
        pos = np.array(position_mm, dtype=np.float64, copy=True)
        return EstimatorState(pos, np.zeros_like(pos))

    def step(
        self,
        state: EstimatorState,
        measured_mm: FloatArray,
        dt_s: float,
        reference_acceleration_mm_s2: FloatArray | float = 0.0,
    ) -> tuple[FloatArray, EstimatorState]:
        """The velocity estimate [mm/s] for this sample and the next state."""
        if self.kind == "backward":
            v = (measured_mm - state.position_mm) / dt_s
            return v, EstimatorState(measured_mm, v)
        if self.kind == "filtered":
            raw = (measured_mm - state.position_mm) / dt_s
            blend = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt_s)
            v = state.velocity_mm_s + blend * (raw - state.velocity_mm_s)
            return v, EstimatorState(measured_mm, v)
        # Type-2 tracking loop, critically damped: both poles at ω.
        w = 2.0 * math.pi * self.bandwidth_hz
        feed = reference_acceleration_mm_s2 if self.use_reference_acceleration else 0.0
        predicted_mm = state.position_mm + dt_s * state.velocity_mm_s
        error_mm = measured_mm - predicted_mm
        position_mm = predicted_mm + (2.0 * w * dt_s) * error_mm
        v = state.velocity_mm_s + dt_s * (w * w * error_mm + feed)
        return v, EstimatorState(position_mm, v)
