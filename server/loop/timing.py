"""The loop's timing, in one place: its scheduling, its wait for the next deadline, what counts as late.

The control loop (:mod:`server.loop.process`) and the bare-loop probe (:mod:`server.bench.latency`)
both use these, so that the probe measures exactly what this host does to the loop's own way of
keeping time, with no work in the period:

- :func:`set_realtime`: SCHED_FIFO at the config's ``loop.realtime_priority`` when granted (no
  CPU affinity is set: the loop runs wherever the kernel puts it);
- :func:`quiet_gc`: the cyclic garbage collector frozen and off (a pass can take milliseconds);
- :func:`wait_period`: sleep until :data:`SPIN_S` before the next deadline, then spin to it; more
  than a period behind, restart the schedule rather than burst to catch up (an *overrun*);
- :func:`phased`: where the deadlines fall on the monotonic clock, half a period off the kernel's
  scheduler tick;
- :data:`LATE_FACTOR`: a period (start to start) longer than this many sample periods is *late*;
  the loop does not count its first period (it has no start before it).
"""

from __future__ import annotations

import contextlib
import gc
import logging
import math
import os
import time
from collections.abc import Callable

log = logging.getLogger("arcsync.loop")

SPIN_S = 4e-4
"""The wait sleeps until this long before a deadline, then spins [s]: a sleep's wake-up is late by
up to a few hundred µs, a spin by a few µs.  The loop rehearses its next period at the spin's
start (:mod:`server.machine.rehearsal`); 300 µs did not always hold it, 400 µs does, and the
cheaper periods saved more CPU than the longer spin costs."""
DEADLINE_PHASE = 0.5
"""Deadlines fall this share of a period after each multiple of the period on the monotonic clock
(``time.perf_counter``), not wherever the loop happened to start.  Linux aligns its scheduler
tick to multiples of the tick period on that clock, and on this host something more fires on
the whole milliseconds too: the bare-loop probe at 1 kHz with its deadlines on the grid (phase
0) measured |period − T| p50 6.1-6.8 µs and p99 26-40 µs; at phase 0.5, p50 0.2-0.5 µs and p99
4-28 µs (interleaved runs, same hour).  Half a period off puts those interrupts in the sleep,
where an idle CPU takes them at no cost to the period, and away from the spin's end and the
period's work.  A loop that started at an arbitrary instant, as before, ran near phase 0 now
and then."""
LATE_FACTOR = 1.5
"""A period longer than this many sample periods is late (``late_periods`` in the loop's status)."""


def set_realtime(priority: int) -> bool:
    """SCHED_FIFO at ``priority`` (1-99) for the calling process; whether it was granted.

    ``priority`` 0 asks for none (False).  When the kernel refuses, a warning is logged and the
    process keeps its normal scheduling."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        log.warning("loop: real-time priority %d not granted (%s); running with normal scheduling", priority, exc)
        return False
    return True


def quiet_gc() -> None:
    """Collect once, freeze what survives and switch the cyclic collector off.

    The loop allocates only short-lived arrays, which reference counting frees; a cyclic pass
    can take milliseconds."""
    gc.collect()
    gc.freeze()
    gc.disable()


def phased(t_s: float, dt_s: float) -> float:
    """The last deadline instant at or before ``t_s`` [s] (``time.perf_counter``): the multiple of
    ``dt_s`` [s] plus :data:`DEADLINE_PHASE` of it.  A loop starts its schedule here and waits
    for the next deadline, one period on."""
    return (math.floor(t_s / dt_s - DEADLINE_PHASE) + DEADLINE_PHASE) * dt_s


def wait_period(
    next_deadline_s: float, dt_s: float, before_spin: Callable[[float], object] | None = None
) -> tuple[float, bool]:
    """Wait for the deadline after ``next_deadline_s`` (``time.perf_counter`` [s]), ``dt_s`` [s] on.

    ``before_spin(deadline)``, if given, runs after the sleep and before the spin (the loop's
    place for work that would otherwise idle; the bare-loop probe gives none).  Returns (the
    deadline waited for, whether the wait overran): when the clock is already more than a period
    past that deadline, it does not wait and the schedule restarts from now (no burst of short
    periods to catch up) on the same phase (:func:`phased`), so the one period after an overrun
    may be short."""
    clock = time.perf_counter
    deadline = next_deadline_s + dt_s
    now = clock()
    if now > deadline + dt_s:
        return phased(now, dt_s), True
    remaining = deadline - now
    if remaining > SPIN_S:
        time.sleep(remaining - SPIN_S)
    if before_spin is not None:
        before_spin(deadline)
    while clock() < deadline:
        pass
    return deadline, False


def probe_starts(period_s: float, n_periods: int, priority: int) -> tuple[list[float], bool, int]:
    """The loop's timing with no work: ``n_periods`` periods of ``period_s`` [s] in this process.

    Takes the loop's scheduling for the calling process for good (SCHED_FIFO at ``priority``
    when granted, the collector off), so it runs in a process of its own (``python -m
    server.loop.timing``, started by :mod:`server.bench.latency`).  Returns (the ``n_periods`` + 1
    period starts, ``time.perf_counter`` [s], where the loop's own periods start: right after the
    wait; whether SCHED_FIFO was granted; the overruns)."""
    realtime = set_realtime(priority)
    quiet_gc()
    starts = [0.0] * (n_periods + 1)
    clock = time.perf_counter
    overruns = 0
    deadline = phased(clock(), period_s)
    for i in range(n_periods + 1):
        starts[i] = clock()
        deadline, overran = wait_period(deadline, period_s)
        overruns += overran
    return starts, realtime, overruns


def _die_with_parent(parent_pid: int) -> bool:
    """Have the kernel kill this process when its parent goes (Linux's PR_SET_PDEATHSIG); whether
    the parent is still ``parent_pid`` (it may have gone before the request was made).

    ``serve`` cannot stop its start-up probe at exit (uvicorn ends the process by re-raising
    SIGTERM, past any atexit hook), and a probe spinning on without its server helps no one."""
    import ctypes
    import signal

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    return os.getppid() == parent_pid


def _probe_main(argv: list[str]) -> int:
    """``python -m server.loop.timing PERIOD_S N_PERIODS PRIORITY PARENT_PID``: one JSON line
    (``realtime``, ``overruns``, ``n``), then the ``n`` period starts as native float64 bytes, on
    stdout.  Exits 1 at once if its parent is no longer ``PARENT_PID``.

    This module imports nothing heavy, so the probe's process costs the host next to nothing
    before it starts timing (``serve`` runs it beside its own start-up)."""
    import array
    import json
    import sys

    if not _die_with_parent(int(argv[3])):
        return 1
    period_s, n_periods, priority = float(argv[0]), int(argv[1]), int(argv[2])
    starts, realtime, overruns = probe_starts(period_s, n_periods, priority)
    head = json.dumps({"realtime": realtime, "overruns": overruns, "n": len(starts)})
    sys.stdout.buffer.write(head.encode("ascii") + b"\n" + array.array("d", starts).tobytes())
    sys.stdout.buffer.flush()
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(_probe_main(sys.argv[1:]))
