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
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from arcsync_core.kernel.estimator_kernel import BACKWARD, FILTERED, OBSERVER, estimate_batch
from arcsync_core.kernel.types import is_vector, trial_rows

FloatArray = NDArray[np.float64]
EstimatorKind = Literal["backward", "filtered", "observer"]
ESTIMATORS: tuple[EstimatorKind, ...] = ("backward", "filtered", "observer")


@dataclass(slots=True)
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
    _constants: tuple[float, tuple[int, float, float, float]] | None = field(
        default=None, init=False, repr=False, compare=False
    )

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

    def constants(self, dt_s: float) -> tuple[int, float, float, float]:
        """The kernel's view of this estimator at period ``dt_s``: (kind code, blend, ω², 2ωTs).

        Kept for the last ``dt_s`` asked (a loop asks for the same one every period)."""
        last = self._constants
        if last is not None and last[0] == dt_s:
            return last[1]
        w = 2.0 * math.pi * self.bandwidth_hz
        blend = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt_s)
        constants = (_KIND_CODES[self.kind], blend, w * w, 2.0 * w * dt_s)
        object.__setattr__(self, "_constants", (dt_s, constants))
        return constants

    def step(
        self,
        state: EstimatorState,
        measured_mm: FloatArray,
        dt_s: float,
        reference_acceleration_mm_s2: FloatArray | float = 0.0,
    ) -> tuple[FloatArray, EstimatorState]:
        """The velocity estimate [mm/s] for this sample and the next state; ``measured_mm`` (n, 3),
        the reference acceleration [mm/s²] (3,), (n, 3) or a scalar.  Computed by the kernel
        (:func:`arcsync_core.kernel.estimator_kernel.estimate_batch`)."""
        kind, blend, w2, position_gain = self.constants(dt_s)
        measured = np.asarray(measured_mm, dtype=np.float64)
        feed = self.use_reference_acceleration and kind == OBSERVER
        velocity = np.empty(measured.shape)
        position = np.empty(measured.shape)
        accel = reference_acceleration_mm_s2
        if isinstance(accel, float | int):
            accel = _ZERO_ACCELERATION if accel == 0 else np.full(3, float(accel))
        constants = (dt_s, blend, w2, position_gain)
        last_position, last_velocity = state.position_mm, state.velocity_mm_s
        if is_vector(accel):  # one acceleration for every trial: the live loop's case, one call
            estimate_batch(kind, last_position, last_velocity, measured, accel, feed, *constants, velocity, position)
        else:
            for i, (a,) in enumerate(trial_rows(measured.shape[0], accel)):
                t = slice(i, i + 1)
                estimate_batch(
                    kind, last_position[t], last_velocity[t], measured[t], a, feed, *constants, velocity[t], position[t]
                )
        return velocity, EstimatorState(position, velocity)


# Left writeable: numba types a read-only array apart, and would compile a second variant.
_ZERO_ACCELERATION = np.zeros(3)
"""The reference acceleration of a step given none [mm/s²] (the kernel only reads it)."""

_KIND_CODES: dict[str, int] = {"backward": BACKWARD, "filtered": FILTERED, "observer": OBSERVER}
