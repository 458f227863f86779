"""The Pareto front of a campaign's evaluations: tracking error against sync error, both minimised."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def pareto_front(tracking_mm: FloatArray, sync_mm: FloatArray) -> IntArray:
    """Indices of the non-dominated points, ordered by tracking error [mm].

    ``tracking_mm``, ``sync_mm``: (n,). A point is dominated when another is no worse in both
    and better in one; non-finite points are never on the front.
    """
    t = np.asarray(tracking_mm, dtype=np.float64)
    s = np.asarray(sync_mm, dtype=np.float64)
    if t.shape != s.shape or t.ndim != 1:
        raise ValueError(f"pareto_front: shapes {t.shape} and {s.shape} must be equal and 1-D")
    finite = np.flatnonzero(np.isfinite(t) & np.isfinite(s))
    # Sorted by tracking, then sync: a point is on the front iff its sync beats every earlier one.
    order = finite[np.lexsort((s[finite], t[finite]))]
    front: list[int] = []
    best_sync = np.inf
    for i in order:
        if s[i] < best_sync:
            front.append(int(i))
            best_sync = float(s[i])
    return np.asarray(front, dtype=np.intp)
