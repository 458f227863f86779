"""The one way the kernel's functions are compiled: ``@compiled`` and ``@compiled_parallel``.

numba compiles on first call and caches the machine code under ``__pycache__`` (keyed on the
source and the CPU), so a second process loads it in milliseconds.  ``fastmath`` stays off: the
kernel must give the numpy implementation's numbers (IEEE order of operations, no contraction
into fused multiply-adds), since the recorded fixtures hold it to 1e-9.

The decorators are typed pass-throughs so that mypy checks the functions' Python signatures
(numba ships no type information).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def compiled(fn: F) -> F:
    """Compile ``fn`` for one thread (``njit``, cached, no fastmath); the signature is kept."""
    return cast(F, numba.njit(cache=True, nogil=True)(fn))


def compiled_parallel(fn: F) -> F:
    """Compile ``fn`` with ``prange`` loops spread over numba's threads (cached, no fastmath)."""
    return cast(F, numba.njit(cache=True, nogil=True, parallel=True)(fn))
