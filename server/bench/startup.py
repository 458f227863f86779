"""``arcsync bench startup``: how long ``arcsync serve`` takes to its first ``200`` of ``GET /api/state``.

Each run starts ``serve`` on a fresh copy of the config (its own empty data folder, as a first
start is) through :mod:`server.bench.launcher`, asks ``GET /api/state`` on a new connection every
:data:`POLL_S` until one answers 200, and takes the time from ``Popen`` to that answer; then the
server is stopped.  Runs alternate between the default (the state server in front) and
``--no-state-server``, so that both see the host alike; the figure is each one's median.  One
run first, not counted, makes sure the compiled kernel's cache is warm (a cold cache compiles
for tens of seconds, which ``serve`` reports in its log; that is not start-up).

On a loaded host the figures stretch with the load: read them against each other, in one run.
"""

from __future__ import annotations

import socket
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from server.bench.launcher import HOST, ServerProcess, copy_config, start_server, stop_server

POLL_S = 0.005
"""How often ``GET /api/state`` is asked while the server starts [s]."""
RUN_TIMEOUT_S = 120.0
"""A run with no 200 within this long has failed [s]."""
TOKEN = "bench-startup-token-0123456789abcdef"
MODES: dict[str, tuple[str, ...]] = {"state_server": (), "no_state_server": ("--no-state-server",)}
"""The two ways ``serve`` runs, by the name their figures carry, and their flags."""


def _state_answers(port: int) -> bool:
    """Whether ``GET /api/state`` on a new connection answers 200 now."""
    try:
        with socket.create_connection((HOST, port), timeout=1.0) as sock:
            sock.sendall(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
            answer = b""
            while len(answer) < 12:
                got = sock.recv(4096)
                if not got:
                    break
                answer += got
            return answer.startswith(b"HTTP/1.1 200")
    except OSError:
        return False


def time_to_state(config: Path, flags: tuple[str, ...] = ()) -> float | None:
    """One start of ``serve`` on a fresh copy of ``config``: seconds from ``Popen`` to the first
    200 of ``GET /api/state``, or None if there was none within :data:`RUN_TIMEOUT_S`."""
    with tempfile.TemporaryDirectory(prefix="arcsync-startup-") as folder:
        copy = copy_config(config, Path(folder))
        t0 = time.perf_counter()
        server: ServerProcess = start_server(copy, TOKEN, extra_args=flags)
        try:
            deadline = time.monotonic() + RUN_TIMEOUT_S
            while time.monotonic() < deadline and server.proc.poll() is None:
                if _state_answers(server.port):
                    return time.perf_counter() - t0
                time.sleep(POLL_S)
            return None
        finally:
            stop_server(server)


def run_startup_bench(config: Path, runs: int = 5) -> dict[str, Any]:
    """``runs`` starts in each mode, alternating, after one start that warms the kernel's cache.

    Keys: ``<mode>_s`` (the median [s]), ``<mode>_runs_s`` (each run [s], None for a run without
    an answer), for the modes of :data:`MODES`; ``runs``, ``config``, ``passed`` (every run answered).
    """
    time_to_state(config)  # warm-up, not counted
    times: dict[str, list[float | None]] = {mode: [] for mode in MODES}
    for _ in range(runs):
        for mode, flags in MODES.items():
            times[mode].append(time_to_state(config, flags))
    figures: dict[str, Any] = {"config": str(config), "runs": runs}
    for mode, got in times.items():
        answered = [t for t in got if t is not None]
        figures[f"{mode}_s"] = statistics.median(answered) if answered else None
        figures[f"{mode}_runs_s"] = got
    figures["passed"] = all(t is not None for got in times.values() for t in got)
    return figures


def format_startup_bench(figures: dict[str, Any]) -> str:
    """The figures as a few readable lines."""

    def seconds(value: float | None) -> str:
        return "no answer" if value is None else f"{value:.3f} s"

    lines = [f"serve start-up to the first 200 of GET /api/state ({figures['config']}, {figures['runs']} runs each)"]
    for mode in MODES:
        runs = ", ".join(seconds(t) for t in figures[f"{mode}_runs_s"])
        lines.append(f"  {mode.replace('_', ' '):<16} median {seconds(figures[f'{mode}_s'])}   ({runs})")
    lines.append("  passed" if figures["passed"] else "  FAILED: a start had no answer")
    return "\n".join(lines)
