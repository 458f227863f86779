"""The live loop's own per-period arithmetic in compiled code: the reference scaled onto the axes,
the errors, the interlock screens, the peak following error and the trace row's vectors.

This is the part of a period outside the estimator and the controller step (those are
:mod:`.estimator_kernel` and :mod:`.controller_kernel`).  As numpy calls on 3-element arrays it
was some thirty calls of about a microsecond of overhead each, most of the loop's own work; here
it is two calls.  Every value is computed with the same floating-point operations, in the same
order, as the numpy code it replaces (``Move.sample``, ``StopRamp.sample``, ``sync_error``, the
machine's float screens), so the numbers are bit for bit those of that code.

Shapes: a reference sample ``out`` (3, 3) rows position [mm], velocity [mm/s], acceleration
[mm/s²]; measurement, velocity and command (1, 3); the adaptive estimates (1, 3, 3); ``errors``
(2, 1, 3) rows tracking and synchronisation error [mm]; the screens' ``bounds`` (N_BOUNDS, 3),
rows named below (the sync-error trip repeated on every axis).
"""

from __future__ import annotations

import math

from arcsync_core.kernel.jit import compiled
from arcsync_core.kernel.types import FloatArray

# Rows of the screens' bounds (see server.machine.safety.PeriodBounds, which packs them).
REFERENCE_LOW, REFERENCE_HIGH, MEASURED_LOW, MEASURED_HIGH, REST, SPAN, FULL_SPEED, SPEED_LIMIT, SYNC_TRIP = range(9)
N_BOUNDS = 9

# What :func:`screen_period` found, first failure first.
PASSES = 0
COMMAND_NOT_FINITE = 1
ESTIMATES_NOT_FINITE = 2
REFERENCE_OUTSIDE = 3
"""The reference left the soft limits: the peak is not updated and the tracking screen not run."""
TRACKING_OUTSIDE = 4
"""Following error, synchronisation error, measured position or speed out of bounds (or the screens
may not run: ``screens`` False); the peak is updated."""


@compiled
def _widen_peak(peak: float, x: float) -> float:
    """The peak after ``x``, as numpy's ``maximum``: NaN if either is NaN, else the larger."""
    if peak != peak or x != x:
        return peak + x
    return x if x > peak else peak


@compiled
def scale_path(out: FloatArray, start_mm: FloatArray, target_mm: FloatArray, s: float, ds: float, dds: float) -> None:
    """A path's sample on every axis into ``out`` (3, 3): position start + (target − start)·s,
    velocity (target − start)·ds, acceleration (target − start)·dds, where ``ds`` and ``dds`` are
    the progress's rates already divided by the duration (and its square)."""
    for a in range(3):
        span = target_mm[a] - start_mm[a]
        out[0, a] = start_mm[a] + span * s
        out[1, a] = span * ds
        out[2, a] = span * dds


@compiled
def stop_ramp_sample(
    out: FloatArray,
    start_mm: FloatArray,
    velocity_mm_s: FloatArray,
    duration_s: float,
    t0_s: float,
    end_s: float,
    t_s: float,
) -> None:
    """A constant-deceleration stop (duration > 0) at one instant ``t_s`` [s] into ``out`` (3, 3)."""
    tau = t_s - t0_s
    if tau < 0.0:
        tau = 0.0
    if tau > duration_s:
        tau = duration_s
    active = t_s >= t0_s and t_s < end_s
    for a in range(3):
        decel = velocity_mm_s[a] / duration_s
        out[0, a] = start_mm[a] + velocity_mm_s[a] * tau - 0.5 * decel * (tau * tau)
        out[1, a] = velocity_mm_s[a] - decel * tau
        out[2, a] = -decel if active else 0.0


@compiled
def write_vectors(
    row: FloatArray,
    vectors_at: int,
    desired_mm: FloatArray,
    measured_mm: FloatArray,
    velocity_mm_s: FloatArray,
    errors_mm: FloatArray,
    command_v: FloatArray,
    estimates: FloatArray,
    estimates_at: int,
) -> None:
    """The trace row's per-axis values into ``row``: from column ``vectors_at`` desired, measured,
    velocity, tracking error, synchronisation error, command (3 each), and from ``estimates_at``
    the estimates (3 × 3, axis-major)."""
    for a in range(3):
        row[vectors_at + a] = desired_mm[a]
        row[vectors_at + 3 + a] = measured_mm[0, a]
        row[vectors_at + 6 + a] = velocity_mm_s[0, a]
        row[vectors_at + 9 + a] = errors_mm[0, 0, a]
        row[vectors_at + 12 + a] = errors_mm[1, 0, a]
        row[vectors_at + 15 + a] = command_v[0, a]
        for j in range(3):
            row[estimates_at + 3 * a + j] = estimates[0, a, j]


@compiled
def _reference_inside(bounds: FloatArray, desired_mm: FloatArray) -> bool:
    # Plain loops, not all(...) over a generator (SIM110): numba compiles loops, not generators.
    for a in range(3):  # noqa: SIM110
        if not (bounds[REFERENCE_LOW, a] <= desired_mm[a] <= bounds[REFERENCE_HIGH, a]):
            return False
    return True


@compiled
def _tracking_inside(
    bounds: FloatArray,
    errors_mm: FloatArray,
    desired_velocity_mm_s: FloatArray,
    measured_mm: FloatArray,
    velocity_mm_s: FloatArray,
) -> bool:
    for a in range(3):
        # The following-error limit: rest + span · min(1, |v| / full speed), a NaN share kept.
        share = abs(desired_velocity_mm_s[a]) / bounds[FULL_SPEED, a]
        if share > 1.0:
            share = 1.0
        if not abs(errors_mm[0, 0, a]) <= bounds[REST, a] + bounds[SPAN, a] * share:
            return False
    for a in range(3):
        if not abs(errors_mm[1, 0, a]) <= bounds[SYNC_TRIP, a]:
            return False
    for a in range(3):
        if not (bounds[MEASURED_LOW, a] <= measured_mm[0, a] <= bounds[MEASURED_HIGH, a]):
            return False
    for a in range(3):  # noqa: SIM110
        if not abs(velocity_mm_s[0, a]) <= bounds[SPEED_LIMIT, a]:
            return False
    return True


@compiled
def screen_period(
    desired_mm: FloatArray,
    desired_velocity_mm_s: FloatArray,
    measured_mm: FloatArray,
    velocity_mm_s: FloatArray,
    command_v: FloatArray,
    estimates: FloatArray,
    check_estimates: bool,
    bounds: FloatArray,
    screens: bool,
    peak_mm: FloatArray,
    errors_mm: FloatArray,
    row: FloatArray,
    vectors_at: int,
    estimates_at: int,
) -> int:
    """An armed period after the controller step: the tracking error desired − measured and the
    synchronisation error e − ē into ``errors_mm`` (2, 1, 3), the screens in order (the command
    finite, the estimates finite when ``check_estimates``, the reference within its bounds, then,
    the peak following error ``peak_mm`` (3,) widened by this period's |e| (NaN kept), the
    tracking screens), and the row's vectors (:func:`write_vectors`).  Returns the first failure
    (a code above) or PASSES; any NaN fails the screen it reaches."""
    for a in range(3):
        errors_mm[0, 0, a] = desired_mm[a] - measured_mm[0, a]
    mean = (errors_mm[0, 0, 0] + errors_mm[0, 0, 1] + errors_mm[0, 0, 2]) * (1.0 / 3.0)
    for a in range(3):
        errors_mm[1, 0, a] = errors_mm[0, 0, a] - mean
    write_vectors(
        row, vectors_at, desired_mm, measured_mm, velocity_mm_s, errors_mm, command_v, estimates, estimates_at
    )
    for a in range(3):
        if not math.isfinite(command_v[0, a]):
            return COMMAND_NOT_FINITE
    if check_estimates:
        for a in range(3):
            for j in range(3):
                if not math.isfinite(estimates[0, a, j]):
                    return ESTIMATES_NOT_FINITE
    if not _reference_inside(bounds, desired_mm):
        return REFERENCE_OUTSIDE
    for a in range(3):
        peak_mm[a] = _widen_peak(peak_mm[a], abs(errors_mm[0, 0, a]))
    if not screens or not _tracking_inside(bounds, errors_mm, desired_velocity_mm_s, measured_mm, velocity_mm_s):
        return TRACKING_OUTSIDE
    return PASSES
