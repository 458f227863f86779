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
def accumulate(
    max_e: float,
    max_es: float,
    sum_e2: float,
    sum_es2: float,
    peak_u: float,
    sum_u2: float,
    saturated: float,
    e: float,
    es: float,
    u: float,
    command_v: float,
    limit_v: float,
) -> tuple[float, float, float, float, float, float, float]:
    """One axis's seven accumulators (the rows of ``acc``, in order) after one sample of
    tracking error ``e``, sync error ``es`` [mm], drive ``u`` and command [V]."""
    return (
        widen_max(max_e, abs(e)),
        widen_max(max_es, abs(es)),
        sum_e2 + e * e,
        sum_es2 + es * es,
        widen_max(peak_u, abs(u)),
        sum_u2 + u * u,
        saturated + (1.0 if abs(command_v) >= limit_v else 0.0),
    )


@compiled
def add_sample(
    acc: FloatArray,
    tracking_mm: FloatArray,
    sync_mm: FloatArray,
    drive_v: FloatArray,
    command_v: FloatArray,
    limit_v: float,
) -> None:
    """Add one sample of one trial: ``acc`` (7, 3), the rest (3,): :func:`add_samples_flat`
    over its three axes."""
    add_samples_flat(acc, tracking_mm, sync_mm, drive_v, command_v, limit_v)


@compiled
def add_samples_flat(
    sums: FloatArray,
    tracking_mm: FloatArray,
    sync_mm: FloatArray,
    drive_v: FloatArray,
    command_v: FloatArray,
    limit_v: float,
) -> None:
    """:func:`add_sample` over L axes of any trials laid out flat: ``sums`` (7, L), the rest
    (L,).  Every column is independent, so the loop vectorises."""
    for c in range(tracking_mm.shape[0]):
        r = accumulate(
            sums[MAX_E, c],
            sums[MAX_ES, c],
            sums[SUM_E2, c],
            sums[SUM_ES2, c],
            sums[PEAK_U, c],
            sums[SUM_U2, c],
            sums[SATURATED, c],
            tracking_mm[c],
            sync_mm[c],
            drive_v[c],
            command_v[c],
            limit_v,
        )
        sums[MAX_E, c] = r[0]
        sums[MAX_ES, c] = r[1]
        sums[SUM_E2, c] = r[2]
        sums[SUM_ES2, c] = r[3]
        sums[PEAK_U, c] = r[4]
        sums[SUM_U2, c] = r[5]
        sums[SATURATED, c] = r[6]


@compiled
def widen_range(lowest: float, highest: float, x: float, first: bool) -> tuple[float, float]:
    """An estimate's range (lowest, highest) after this sample's value ``x`` (started at ``x``
    if ``first``); a NaN ``x`` makes both NaN, and a range that holds a NaN keeps it (no
    comparison with NaN holds).  Selects, no branches, so that loops of it vectorise."""
    reset = first or x != x
    below = x < lowest
    return (x if (reset or below) else lowest), (x if (reset or (not below and x > highest)) else highest)


@compiled
def add_estimates(est_min: FloatArray, est_max: FloatArray, estimates: FloatArray, first: bool) -> None:
    """Widen one trial's (3, 3) estimate ranges by this sample's estimates (start them if ``first``)."""
    for a in range(3):
        for j in range(3):
            lo, hi = widen_range(est_min[a, j], est_max[a, j], estimates[a, j], first)
            est_min[a, j] = lo
            est_max[a, j] = hi


@compiled
def add_estimates_flat(est_min: FloatArray, est_max: FloatArray, estimates: FloatArray, first: bool) -> None:
    """:func:`add_estimates` over L estimates of any trials laid out flat, all (L,)."""
    for c in range(estimates.shape[0]):
        lo, hi = widen_range(est_min[c], est_max[c], estimates[c], first)
        est_min[c] = lo
        est_max[c] = hi


@compiled
def add_batch(
    acc: FloatArray,
    tracking_mm: FloatArray,
    sync_mm: FloatArray,
    drive_v: FloatArray,
    command_v: FloatArray,
    limit_v: float,
) -> None:
    """:func:`add_sample` over (n, 3) trials, ``acc`` (n, 7, 3).  (Trials indexed, not passed
    as rows: a view's reference count would cost more than the sums.)"""
    for i in range(tracking_mm.shape[0]):
        for a in range(3):
            r = accumulate(
                acc[i, MAX_E, a],
                acc[i, MAX_ES, a],
                acc[i, SUM_E2, a],
                acc[i, SUM_ES2, a],
                acc[i, PEAK_U, a],
                acc[i, SUM_U2, a],
                acc[i, SATURATED, a],
                tracking_mm[i, a],
                sync_mm[i, a],
                drive_v[i, a],
                command_v[i, a],
                limit_v,
            )
            for row in range(N_ROWS):
                acc[i, row, a] = r[row]


@compiled
def add_estimates_batch(est_min: FloatArray, est_max: FloatArray, estimates: FloatArray, first: bool) -> None:
    """:func:`add_estimates` over (n, 3, 3) trials."""
    for i in range(estimates.shape[0]):
        for a in range(3):
            for j in range(3):
                lo, hi = widen_range(est_min[i, a, j], est_max[i, a, j], estimates[i, a, j], first)
                est_min[i, a, j] = lo
                est_max[i, a, j] = hi
