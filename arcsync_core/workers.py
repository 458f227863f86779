"""How many threads the compiled batch may spread trials over, known without importing numba.

numba sizes its thread pool once, at import: ``NUMBA_NUM_THREADS`` if set, else the CPUs this
process may run on.  The command line needs that number to build its parser (``--workers``'
bound and help) for every command, ``serve`` included, which never runs a batch; importing numba
to read it cost ``serve`` ~0.6 s before it could load its config and start the loop process.
:func:`arcsync_core.simulate_compiled.available_workers` reads numba's own figure;
``tests/core/test_workers.py`` holds the two equal.
"""

from __future__ import annotations

import os


def available_workers() -> int:
    """The threads numba's pool will have [-]: ``NUMBA_NUM_THREADS``, else the CPUs of this
    process's affinity mask (at least 1), as numba's ``config.NUMBA_NUM_THREADS`` computes it."""
    configured = os.environ.get("NUMBA_NUM_THREADS")
    if configured is not None:
        return int(configured)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux: numba falls back to the CPU count too
        return max(1, os.cpu_count() or 1)
