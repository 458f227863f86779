"""The run metrics' accumulators in compiled code (:class:`arcsync_core.metrics.MetricsAccumulator`).

``acc`` is (n, 7, 3) per trial: rows max |e|, max |es| [mm], Σe², Σes² [mm²], peak |drive| [V],
Σdrive² [V²], saturated samples; ``est_min`` / ``est_max`` (n, 3, 3) the range every estimate
took.  Maxima and minima propagate NaN, as numpy's ``maximum`` does, so a run that went
non-finite says so in its metrics.
"""

from __future__ import annotations

import numpy as np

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
    i: int,
    tracking_mm: FloatArray,
    sync_mm: FloatArray,
    drive_v: FloatArray,
    command_v: FloatArray,
    limit_v: float,
) -> None:
    """Add one sample of trial ``i``: ``acc`` (n, 7, 3), the rest (3,).  (The trial is indexed,
    not passed as a row: a view's reference count would cost more than the sums.)"""
    for a in range(3):
        e = tracking_mm[a]
        es = sync_mm[a]
        u = drive_v[a]
        acc[i, MAX_E, a] = widen_max(acc[i, MAX_E, a], abs(e))
        acc[i, MAX_ES, a] = widen_max(acc[i, MAX_ES, a], abs(es))
        acc[i, SUM_E2, a] += e * e
        acc[i, SUM_ES2, a] += es * es
        acc[i, PEAK_U, a] = widen_max(acc[i, PEAK_U, a], abs(u))
        acc[i, SUM_U2, a] += u * u
        if abs(command_v[a]) >= limit_v:
            acc[i, SATURATED, a] += 1.0


@compiled
def add_estimates(est_min: FloatArray, est_max: FloatArray, i: int, estimates: FloatArray, first: bool) -> None:
    """Widen trial ``i``'s estimate ranges (``est_min``, ``est_max`` (n, 3, 3)) by this sample's
    estimates (3, 3) (start them if ``first``)."""
    for a in range(3):
        for j in range(3):
            x = estimates[a, j]
            if first or x != x:
                est_min[i, a, j] = x
                est_max[i, a, j] = x
            elif x < est_min[i, a, j]:
                est_min[i, a, j] = x  # (a range that holds a NaN keeps it: no comparison with NaN holds)
            elif x > est_max[i, a, j]:
                est_max[i, a, j] = x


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
    e = np.empty(3)
    es = np.empty(3)
    u = np.empty(3)
    c = np.empty(3)
    for i in range(tracking_mm.shape[0]):
        for a in range(3):
            e[a] = tracking_mm[i, a]
            es[a] = sync_mm[i, a]
            u[a] = drive_v[i, a]
            c[a] = command_v[i, a]
        add_sample(acc, i, e, es, u, c, limit_v)


@compiled
def add_estimates_batch(est_min: FloatArray, est_max: FloatArray, estimates: FloatArray, first: bool) -> None:
    """:func:`add_estimates` over (n, 3, 3) trials."""
    row = np.empty((3, 3))
    for i in range(estimates.shape[0]):
        for a in range(3):
            for j in range(3):
                row[a, j] = estimates[i, a, j]
        add_estimates(est_min, est_max, i, row, first)
