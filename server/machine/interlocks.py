"""The interlocks checked every armed period, as functions of the limits and the period's values.

Each check returns the :class:`Trip` it calls for (code, message naming axis, value and limit), or
None; the machine acts on it.  Every comparison is written so that NaN trips (``not x <= limit``).

Every period first runs the screens (:func:`reference_passes`, :func:`tracking_passes`): the same
comparisons in plain floats on :class:`~server.machine.safety.PeriodBounds`, True exactly when the
numpy check would return None (NaN fails them too).  Only when a screen fails does the machine
call the numpy check, which then finds the axis and words the trip; so the checks are as strict
as ever, every period, at a fraction of numpy's per-call cost on 3-element arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from server.machine.safety import PeriodBounds, SafetyLimits

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Trip:
    """A category-0 trip the machine must take: its code, message and axis (None: not one axis)."""

    code: str
    message: str
    axis: int | None = None


def check_reference(limits: SafetyLimits, desired_mm: FloatArray) -> Trip | None:
    """A trip if the reference (3,) [mm] left the soft limits: checked first, before the machine
    counts this period's following error into its peak."""
    axis = limits.inside_soft_limits(desired_mm, 1e-6)
    if axis is None:
        return None
    return Trip(
        "soft_limit",
        f"axis {axis} desired position {desired_mm[axis]:.6g} mm left the soft limits "
        f"[{limits.soft_min_mm[axis]:g}, {limits.soft_max_mm[axis]:g}] mm",
        axis,
    )


def check_tracking(
    limits: SafetyLimits,
    tracking_mm: FloatArray,
    sync_mm: FloatArray,
    desired_velocity_mm_s: FloatArray,
    measured_mm: FloatArray,
    velocity_mm_s: FloatArray,
) -> Trip | None:
    """The first interlock this period's values break, each argument (3,) [mm], [mm/s]: following
    error (speed-dependent limit), synchronisation error, the measured position within the soft
    limits' margin, and the measured speed within the overspeed margin."""
    abs_e = np.abs(tracking_mm)
    limit = limits.following_limit_mm(desired_velocity_mm_s)
    over = np.nonzero(~(abs_e <= limit))[0]
    if over.size:
        axis = int(over[0])
        return Trip(
            "following_error",
            f"axis {axis} following error {abs_e[axis]:.4g} mm exceeds its limit {limit[axis]:.4g} mm "
            f"at {abs(desired_velocity_mm_s[axis]):.4g} mm/s",
            axis,
        )
    abs_es = np.abs(sync_mm)
    worst = int(np.argmax(abs_es))
    if not abs_es[worst] <= limits.sync_error_trip_mm:
        return Trip(
            "sync_error",
            f"axis {worst} synchronisation error {abs_es[worst]:.4g} mm exceeds {limits.sync_error_trip_mm:g} mm",
            worst,
        )
    # After following error: it names a failing axis best (an encoder jump is a speed spike too).
    outside = limits.inside_soft_limits(measured_mm, limits.soft_limit_margin_mm)
    if outside is not None:
        return Trip(
            "soft_limit",
            f"axis {outside} measured position {measured_mm[outside]:.6g} mm is beyond its soft "
            f"limits [{limits.soft_min_mm[outside]:g}, {limits.soft_max_mm[outside]:g}] mm by more than "
            f"{limits.soft_limit_margin_mm[outside]:g} mm",
            outside,
        )
    speed = np.abs(velocity_mm_s)
    fast = np.nonzero(~(speed <= limits.max_velocity_mm_s + limits.overspeed_margin_mm_s))[0]
    if fast.size:
        axis = int(fast[0])
        return Trip(
            "overspeed",
            f"axis {axis} measured speed {speed[axis]:.4g} mm/s exceeds its limit "
            f"{limits.max_velocity_mm_s[axis]:g} mm/s by more than {limits.overspeed_margin_mm_s[axis]:g} mm/s",
            axis,
        )
    return None


def all_finite(values: list[float]) -> bool:
    """Whether every value is finite: ``np.all(np.isfinite(x))`` on ``x.ravel().tolist()``, at a
    fifth of its cost on the loop's 3- and 9-element arrays."""
    return all(map(math.isfinite, values))


def reference_passes(bounds: PeriodBounds, desired_mm: list[float]) -> bool:
    """Whether :func:`check_reference` would pass the reference (3 floats) [mm]."""
    lo, hi = bounds.reference_low_mm, bounds.reference_high_mm
    x0, x1, x2 = desired_mm
    return lo[0] <= x0 <= hi[0] and lo[1] <= x1 <= hi[1] and lo[2] <= x2 <= hi[2]


def tracking_passes(
    bounds: PeriodBounds,
    tracking_mm: list[float],
    sync_mm: list[float],
    desired_velocity_mm_s: list[float],
    measured_mm: list[float],
    velocity_mm_s: list[float],
) -> bool:
    """Whether :func:`check_tracking` would pass these values (3 floats each) [mm], [mm/s]: the same
    comparisons, each bound computed with the same operations (``SafetyLimits.following_limit_mm``:
    rest + (speed - rest) * min(1, |v| / full speed), NaN kept), any NaN failing."""
    if not bounds.screens:
        return False
    rest, span, full = bounds.rest_mm, bounds.span_mm, bounds.full_speed_mm_s
    for axis in range(3):
        share = abs(desired_velocity_mm_s[axis]) / full[axis]
        if share > 1.0:  # np.minimum(1.0, share), which keeps a NaN share NaN
            share = 1.0
        if not abs(tracking_mm[axis]) <= rest[axis] + span[axis] * share:
            return False
    trip = bounds.sync_trip_mm
    if not (abs(sync_mm[0]) <= trip and abs(sync_mm[1]) <= trip and abs(sync_mm[2]) <= trip):
        return False
    lo, hi = bounds.measured_low_mm, bounds.measured_high_mm
    x0, x1, x2 = measured_mm
    if not (lo[0] <= x0 <= hi[0] and lo[1] <= x1 <= hi[1] and lo[2] <= x2 <= hi[2]):
        return False
    fast = bounds.speed_limit_mm_s
    return abs(velocity_mm_s[0]) <= fast[0] and abs(velocity_mm_s[1]) <= fast[1] and abs(velocity_mm_s[2]) <= fast[2]
