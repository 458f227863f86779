"""Array types the kernel's signatures use (numpy's, for mypy; numba infers its own)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_FLOAT64 = np.dtype(np.float64)


def is_vector(a: object) -> bool:
    """Whether ``a`` is a (3,) contiguous float64 array in native byte order: what the kernel's
    ``*_shared`` steps take as it is (any other layout would make numba compile a variant, which
    the loop process forbids once frozen).  Attribute reads only: it runs every period."""
    return type(a) is np.ndarray and a.dtype is _FLOAT64 and a.shape == (3,) and a.strides == (8,)


def trial_rows(n: int, *references: object) -> list[tuple[FloatArray, ...]]:
    """For each of the ``n`` trials, its row of every reference as a contiguous (3,) float64
    vector (a reference may be (3,), (n, 3), (1, 3) or a scalar, broadcast to the trials): for
    callers whose references are not all :func:`is_vector` already."""
    arrays = [np.ascontiguousarray(np.broadcast_to(np.asarray(r, dtype=np.float64), (n, 3))) for r in references]
    return [tuple(a[i] for a in arrays) for i in range(n)]
