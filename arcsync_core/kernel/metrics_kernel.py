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
def widen_max(running: float, x: float) -> float:
    """The running maximum after ``x``: NaN from the first NaN on, as numpy's ``maximum``, in
    two comparisons (a NaN ``running`` stays, since neither holds for it)."""
    if x > running or x != x:
        return x
    return running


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
        acc[MAX_E, a] = widen_max(acc[MAX_E, a], abs(e))
        acc[MAX_ES, a] = widen_max(acc[MAX_ES, a], abs(es))
        acc[SUM_E2, a] += e * e
        acc[SUM_ES2, a] += es * es
        acc[PEAK_U, a] = widen_max(acc[PEAK_U, a], abs(u))
        acc[SUM_U2, a] += u * u
        if abs(command_v[a]) >= limit_v:
            acc[SATURATED, a] += 1.0


@compiled
def add_estimates(est_min: FloatArray, est_max: FloatArray, estimates: FloatArray, first: bool) -> None:
    """Widen one trial's (3, 3) estimate ranges by this sample's estimates (start them if ``first``)."""
    for a in range(3):
        for j in range(3):
            x = estimates[a, j]
            if first or x != x:
                est_min[a, j] = x
                est_max[a, j] = x
            elif x < est_min[a, j]:
                est_min[a, j] = x  # (a range that holds a NaN keeps it: no comparison with NaN holds)
            elif x > est_max[a, j]:
                est_max[a, j] = x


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
