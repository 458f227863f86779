"""The one way the kernel's functions are compiled: ``@compiled`` and ``@compiled_parallel``.

numba compiles on first call and caches the machine code on disk, so a second process loads
it in milliseconds.  Its cache is keyed on each function's own source file only: a cached
caller keeps the old code of a callee edited in another file.  So the cache lives in a folder
named after a hash of every kernel source (and numba's version): any edit starts a fresh one.
The folder is ``$ARCSYNC_KERNEL_CACHE`` or ``~/.cache/arcsync/kernel``, under ``<hash>/``.

``error_model="numpy"``: a division by zero gives inf or NaN as numpy does (which the machine's
interlocks catch) instead of raising inside the kernel.  ``fastmath`` stays off: the kernel
must give the numpy implementation's numbers (IEEE order of operations, no fused multiply-add
contraction), as the recorded fixtures check to 1e-9.  Inlining is left to LLVM: numba's own
``inline="always"`` measured 25 % slower on the closed loop (its inlined array arguments keep
their reference counting, which LLVM's inlining of the compiled callees avoids).  LLVM's
default threshold (225) leaves the controller, plant and metrics steps as calls from the
batch's loops, each passing its arrays as ~60 words on the stack, spilling the loop's state
around it and keeping the friction sub-step loop from vectorising; :data:`INLINE_THRESHOLD`
inlines them (the batch on one core, reference scenario: 161 → 77 ns per trial and sample).
It is an LLVM option of the whole process, set when this module is imported (before anything
is compiled), and only numba compiles with LLVM here.

The decorators are typed pass-throughs so that mypy checks the functions' Python signatures
(numba ships no type information).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba
from llvmlite import binding as llvm

F = TypeVar("F", bound=Callable[..., Any])

INLINE_THRESHOLD = 1500
"""LLVM's inlining threshold for the kernel (see the module docstring)."""
llvm.set_option("arcsync", f"-inline-threshold={INLINE_THRESHOLD}")

KERNEL_DIR = Path(__file__).resolve().parent


def source_hash() -> str:
    """A short hash of every kernel source file and numba's version: the cache's folder name."""
    digest = hashlib.sha256(numba.__version__.encode())
    for path in sorted(KERNEL_DIR.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_dir() -> Path:
    """Where this version of the kernel's compiled code is kept."""
    root = os.environ.get("ARCSYNC_KERNEL_CACHE") or str(Path.home() / ".cache" / "arcsync" / "kernel")
    return Path(root) / source_hash()


_CACHE_DIR = str(cache_dir())


def _jit(fn: F, **options: Any) -> F:
    # numba reads CACHE_DIR when a dispatcher is made: point it at this version's folder for
    # our functions only, and put back whatever another user of numba in the process set.
    previous = numba.config.CACHE_DIR  # type: ignore[attr-defined]
    numba.config.CACHE_DIR = _CACHE_DIR  # type: ignore[attr-defined]
    try:
        return cast(F, numba.njit(cache=True, nogil=True, error_model="numpy", **options)(fn))
    finally:
        numba.config.CACHE_DIR = previous  # type: ignore[attr-defined]


def compiled(fn: F) -> F:
    """Compile ``fn`` for one thread (cached); the signature is kept."""
    return _jit(fn)


def compiled_parallel(fn: F) -> F:
    """Compile ``fn`` with ``prange`` loops spread over numba's threads (cached)."""
    return _jit(fn, parallel=True)
