"""The run metrics' accumulators in compiled code (:class:`arcsync_core.metrics.MetricsAccumulator`).

``acc`` is (n, 7, 3) per trial: rows max |e|, max |es| [mm], Σe², Σes² [mm²], peak |drive| [V],
Σdrive² [V²], saturated samples; ``est_min`` / ``est_max`` (n, 3, 3) the range every estimate
took.  Maxima and minima propagate NaN, as numpy's ``maximum`` does, so a run that went
non-finite says so in its metrics.
"""

from __future__ import annotations

from arcsync_core.kernel.jit import compiled
from arcsync_core.kernel.types import FloatArray

MAX_E, MAX_ES, SUM_E2, SUM_ES2, PEAK_U, SUM_U2, SATURATED = range(7)
N_ROWS = 7


@compiled
def nan_max(a: float, b: float) -> float:
    """max(a, b), NaN if either is NaN (numpy's ``maximum``)."""
    if a != a or b != b:
        return a + b
    return a if a >= b else b


@compiled
def nan_min(a: float, b: float) -> float:
    """min(a, b), NaN if either is NaN (numpy's ``minimum``)."""
    if a != a or b != b:
        return a + b
    return a if a <= b else b


@compiled
def add_sample(
    acc: FloatArray,
    tracking_mm: FloatArray,
    sync_mm: FloatArray,
    drive_v: FloatArray,
    command_v: FloatArray,
    limit_v: float,
) -> None:
    """Add one sample of one trial: ``acc`` (7, 3), the rest (3,)."""
    for a in range(3):
        e = tracking_mm[a]
        es = sync_mm[a]
        u = drive_v[a]
        acc[MAX_E, a] = nan_max(acc[MAX_E, a], abs(e))
        acc[MAX_ES, a] = nan_max(acc[MAX_ES, a], abs(es))
        acc[SUM_E2, a] += e * e
        acc[SUM_ES2, a] += es * es
        acc[PEAK_U, a] = nan_max(acc[PEAK_U, a], abs(u))
        acc[SUM_U2, a] += u * u
        if abs(command_v[a]) >= limit_v:
            acc[SATURATED, a] += 1.0


@compiled
def add_estimates(est_min: FloatArray, est_max: FloatArray, estimates: FloatArray, first: bool) -> None:
    """Widen one trial's (3, 3) estimate ranges by this sample's estimates (start them if ``first``)."""
    for a in range(3):
        for j in range(3):
            x = estimates[a, j]
            if first:
                est_min[a, j] = x
                est_max[a, j] = x
            else:
                est_min[a, j] = nan_min(est_min[a, j], x)
                est_max[a, j] = nan_max(est_max[a, j], x)


@compiled
def add_batch(
    acc: FloatArray,
    tracking_mm: FloatArray,
    sync_mm: FloatArray,
    drive_v: FloatArray,
    command_v: FloatArray,
    limit_v: float,
) -> None:
    """:func:`add_sample` over (n, 3) trials, ``acc`` (n, 7, 3)."""
    for i in range(tracking_mm.shape[0]):
        add_sample(acc[i], tracking_mm[i], sync_mm[i], drive_v[i], command_v[i], limit_v)


@compiled
def add_estimates_batch(est_min: FloatArray, est_max: FloatArray, estimates: FloatArray, first: bool) -> None:
    """:func:`add_estimates` over (n, 3, 3) trials."""
    for i in range(estimates.shape[0]):
        add_estimates(est_min[i], est_max[i], estimates[i], first)
