"""The interlocks checked every armed period, as functions of the limits and the period's values.

Each check returns the :class:`Trip` it calls for (code, message naming axis, value and limit), or
None; the machine acts on it.  Every comparison is written so that NaN trips (``not x <= limit``).

Every period first runs the screens (:func:`arcsync_core.kernel.period_kernel.screen_period`,
compiled): the same comparisons on :class:`~server.machine.safety.PeriodBounds`, refusing exactly
what these checks refuse (NaN fails them too).  Only when a screen fails does the machine call the
check here, which then finds the axis and words the trip; so the checks are as strict as ever,
every period, at a fraction of numpy's per-call cost on 3-element arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from server.machine.safety import SafetyLimits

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
