"""Array types the kernel's signatures use (numpy's, for mypy; numba infers its own)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_FLOAT64 = np.dtype(np.float64)


def is_vector(a: object) -> bool:
    """Whether ``a`` is a (3,) contiguous, writeable float64 array in native byte order: what the
    kernel's steps take as it is (any other layout or a read-only array would make numba compile
    a variant, which the loop process forbids once frozen).  The dtype is compared by value: an
    array numba or pickle made carries an equal dtype that is not numpy's own instance."""
    if type(a) is not np.ndarray or a.shape != (3,) or a.dtype != _FLOAT64:
        return False
    flags = a.flags
    return bool(flags.c_contiguous and flags.writeable)


def trial_rows(n: int, *references: object) -> list[tuple[FloatArray, ...]]:
    """For each of the ``n`` trials, its row of every reference as a contiguous (3,) float64
    vector (a reference may be (3,), (n, 3), (1, 3) or a scalar, broadcast to the trials): for
    callers whose references are not all :func:`is_vector` already."""
    # Fresh writeable copies: a broadcast is read-only, and numba types read-only arrays apart.
    arrays = [np.array(np.broadcast_to(np.asarray(r, dtype=np.float64), (n, 3)), order="C") for r in references]
    return [tuple(a[i] for a in arrays) for i in range(n)]
