"""The velocity estimators in compiled code (the models of :mod:`arcsync_core.estimators`).

Kinds by code: 0 backward difference, 1 filtered backward difference, 2 type-2 tracking
observer.  The caller derives the constants once (:func:`arcsync_core.estimators.VelocityEstimator.constants`):
``blend`` = 1 − exp(−2π f_c Ts), ``w2`` = ω², ``position_gain`` = 2 ω Ts, so that the period does
no transcendental work.
"""

from __future__ import annotations

from arcsync_core.kernel.jit import compiled
from arcsync_core.kernel.types import FloatArray

BACKWARD = 0
FILTERED = 1
OBSERVER = 2


@compiled
def estimate_axis(
    kind: int,
    last_position_mm: float,
    last_velocity_mm_s: float,
    measured_mm: float,
    dt_s: float,
    blend: float,
    w2: float,
    position_gain: float,
    feed_mm_s2: float,
) -> tuple[float, float]:
    """One axis: (velocity estimate [mm/s], the estimator's new position state [mm]).

    ``feed_mm_s2`` is the observer's acceleration feed-forward (0 when it is not used).
    """
    if kind == BACKWARD:
        return (measured_mm - last_position_mm) / dt_s, measured_mm
    if kind == FILTERED:
        raw = (measured_mm - last_position_mm) / dt_s
        return last_velocity_mm_s + blend * (raw - last_velocity_mm_s), measured_mm
    # Type-2 tracking loop, critically damped: both poles at ω.
    predicted_mm = last_position_mm + dt_s * last_velocity_mm_s
    error_mm = measured_mm - predicted_mm
    return last_velocity_mm_s + dt_s * (w2 * error_mm + feed_mm_s2), predicted_mm + position_gain * error_mm


@compiled
def estimate_batch(
    kind: int,
    last_position_mm: FloatArray,
    last_velocity_mm_s: FloatArray,
    measured_mm: FloatArray,
    acceleration_mm_s2: FloatArray,
    use_feed: bool,
    dt_s: float,
    blend: float,
    w2: float,
    position_gain: float,
    out_velocity_mm_s: FloatArray,
    out_position_mm: FloatArray,
) -> None:
    """Every trial and axis, (n, 3), with one reference acceleration (3,) for every trial, as the
    live loop has (callers with one per trial step the trials one at a time)."""
    for i in range(measured_mm.shape[0]):
        for a in range(3):
            feed = acceleration_mm_s2[a] if use_feed else 0.0
            v, p = estimate_axis(
                kind,
                last_position_mm[i, a],
                last_velocity_mm_s[i, a],
                measured_mm[i, a],
                dt_s,
                blend,
                w2,
                position_gain,
                feed,
            )
            out_velocity_mm_s[i, a] = v
            out_position_mm[i, a] = p
