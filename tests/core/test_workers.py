"""The command line's thread count, read without numba, is numba's own."""

from __future__ import annotations

import os
import subprocess
import sys

from arcsync_core import simulate_compiled, workers


def test_the_light_count_equals_numbas() -> None:
    assert workers.available_workers() == simulate_compiled.available_workers()


def test_numba_num_threads_is_read_as_numba_reads_it() -> None:
    # A fresh interpreter: numba reads NUMBA_NUM_THREADS once, at its import.
    code = (
        "from arcsync_core import simulate_compiled, workers;"
        "print(workers.available_workers(), simulate_compiled.available_workers())"
    )
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["1", "1"]
