"""The loop benchmark: the control loop's own cost per period, without HTTP and without the HAL.

Three measurements on one config (the sim HAL; default ``configs/reference.yaml``), the machine
enabled and given 30 mm cycloidal moves of 1 s, alternately to 30 mm and back to 0 mm, one every
1.5 s, so that it is moving most of the time:

1. **machine** — :meth:`Machine.cycle_into` called back to back in this process for ``periods``
   periods (no clock, no sleep, no pipes): what the period's code costs with warm caches.
2. **machine, paced** — the same calls at the loop's rate in this process, at the loop's
   real-time priority where granted, each period's start waited for by spinning, never sleeping:
   no other work runs on the core between periods, so the caches stay warm, and what is left
   above the back-to-back figures is what the host itself does to a period (interrupts, a
   hypervisor, neighbours on the same physical core) over a stretch as long as the loop
   process's.  Measured one after the other, the two stretches meet different moments of a
   shared host; a paced p99 above a target says the host alone exceeded it in its stretch.
3. **loop process** — the real loop process (:class:`server.loop.client.LoopClient`, SCHED_FIFO
   where allowed) for ``seconds``, its ring rows read as they come: what the service's loop
   spends per period, after each period's sleep has let other work run on its core.  Its status
   block's compute and busy histograms are read too, and their p99 bounds reported beside the
   rows' exact p99, to show the bins resolve the targets.

Per period: **compute** is the velocity estimate and the controller step (with the command-lag
prediction and the interlock screens, since they are one compiled call,
:func:`arcsync_core.kernel.live_kernel.live_period`); **busy** is all of the
loop's work in the period (command polling, the trajectory, interlocks, move lifecycle, trace
row) apart from the time inside the HAL (with the sim HAL, the simulated plant: a real drive's own
work); **outside** is busy − compute, this module's subject.  Targets (the period is 1 ms):
compute p99 ≤ 2 % and busy p99 ≤ 5 % of the period in the loop process.
"""

from __future__ import annotations

import gc
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from server.bench.service_figures import histogram_quantile_bound
from server.config import load_config
from server.loop.build import build_machine
from server.loop.client import LoopClient
from server.loop.shared import BUSY_COL, COMPUTE_BIN_US, COMPUTE_COL, HAL_COL, PERIOD_COL
from server.loop.timing import phased, set_realtime
from server.machine.commands import Enable, QueueMove
from server.machine.moves import MoveRequest
from server.machine.trace import N_COLUMNS

FloatArray = NDArray[np.float64]

TARGET_COMPUTE_SHARE = 0.02
"""The loop process's compute p99 may be at most this share of the period (2 %)."""
TARGET_BUSY_SHARE = 0.05
"""... and its busy time p99 at most this share (5 %)."""
MOVE_EVERY_S = 1.5
"""A move is queued this often [s] (each takes 1 s)."""
MOVE_MM = 30.0
"""The moves' targets alternate between this and 0 mm on every axis."""


def _move(k: int) -> QueueMove:
    target = MOVE_MM if k % 2 else 0.0
    return QueueMove(MoveRequest(k, (target, target, target), duration_s=1.0))


def _percentiles(values_us: FloatArray) -> dict[str, float]:
    if not len(values_us):
        return {"p50": math.nan, "p99": math.nan, "p999": math.nan, "max": math.nan}
    p50, p99, p999 = np.percentile(values_us, [50.0, 99.0, 99.9]).tolist()
    return {"p50": p50, "p99": p99, "p999": p999, "max": float(np.max(values_us))}


def _time_periods(config: Path, periods: int, *, paced: bool) -> tuple[FloatArray, str]:
    """``periods`` calls of Machine.cycle_into on a fresh machine, enabled and given the bench's
    moves: back to back, or (``paced``) each start waited for by spinning to the next deadline
    at the machine's rate.  Returns ((periods, 3) busy, compute and HAL [µs]; the final state)."""
    machine, _ = build_machine(str(config))
    try:
        row = np.empty(N_COLUMNS)
        machine.cycle_into(row)  # the first reading, and any compilation, before anything is timed
        machine.handle(Enable())
        every = max(1, round(MOVE_EVERY_S / machine.dt_s))
        times = np.empty((periods, 3))
        clock = time.perf_counter
        dt = machine.dt_s
        deadline = phased(clock(), dt) + dt
        gc.collect()
        gc.disable()  # as in the loop process
        try:
            for i in range(periods):
                if paced:
                    while clock() < deadline:
                        pass
                    deadline += dt
                if i % every == 0:
                    machine.handle(_move(i // every + 1))
                start = clock()
                machine.cycle_into(row)
                elapsed = clock() - start
                times[i] = (elapsed - machine.hal_time_s, machine.step_time_s, machine.hal_time_s)
                machine.events = []
        finally:
            gc.enable()
        state = machine.state.value
    finally:
        machine.hal.close()
    return times * 1e6, state


def _figures(us: FloatArray) -> dict[str, dict[str, float]]:
    """p50/p99/p99.9/max [µs] of busy, compute, outside and HAL from (n, 3) busy, compute, HAL."""
    return {
        "busy_us": _percentiles(us[:, 0]),
        "compute_us": _percentiles(us[:, 1]),
        "outside_us": _percentiles(us[:, 0] - us[:, 1]),
        "hal_us": _percentiles(us[:, 2]),
    }


def machine_figures(config: Path, periods: int) -> dict[str, Any]:
    """Machine.cycle_into back to back, ``periods`` times: p50/p99/p99.9/max [µs] of busy, compute, outside and HAL."""
    us, state = _time_periods(config, periods, paced=False)
    return {"periods": periods, "final_state": state, **_figures(us)}


def paced_figures(config: Path, periods: int, priority: int) -> dict[str, Any]:
    """Machine.cycle_into once per period at the loop's rate for ``periods`` periods, each start
    waited for by spinning (see the module docstring, 2.), at SCHED_FIFO ``priority`` when
    granted: p50/p99/p99.9/max [µs] of busy, compute, outside and HAL, and whether it ran real-time."""
    previous = os.sched_getscheduler(0), os.sched_getparam(0)
    realtime = set_realtime(priority)
    try:
        us, _ = _time_periods(config, periods, paced=True)
    finally:
        if realtime:
            os.sched_setscheduler(0, previous[0], previous[1])
    return {"periods": periods, "realtime": realtime, **_figures(us)}


def _histogram_p99_us(counts: FloatArray) -> float:
    edges_s = [(b + 1) * COMPUTE_BIN_US * 1e-6 for b in range(len(counts) - 1)] + [math.inf]
    return histogram_quantile_bound(edges_s, [int(n) for n in counts], 0.99) * 1e6


def loop_process_figures(config: Path, seconds: float) -> dict[str, Any]:
    """The real loop process for ``seconds``: the ring rows' p50/p99/p99.9/max [µs] of busy, compute,
    outside, HAL and period, the status block's histogram p99 bounds, late periods, and whether it ran at SCHED_FIFO."""
    client = LoopClient(config)
    try:
        client.call(Enable())
        before_compute = client.status.compute_histogram.copy()
        before_busy = client.status.busy_histogram.copy()
        before_late = int(client.status.late_periods)
        index = client.ring.count
        chunks: list[FloatArray] = []
        lost = 0
        start = time.monotonic()
        next_move, k = start, 0
        while (now := time.monotonic()) - start < seconds:
            if now >= next_move:
                k += 1
                client.call(_move(k))
                next_move += MOVE_EVERY_S
            while client.events.poll():
                client.events.recv()
            rows, index, gone = client.ring.read_since(index, (BUSY_COL, COMPUTE_COL, HAL_COL, PERIOD_COL))
            chunks.append(rows)
            lost += gone
            time.sleep(0.1)
        compute_counts = client.status.compute_histogram - before_compute
        busy_counts = client.status.busy_histogram - before_busy
        late = int(client.status.late_periods) - before_late
        realtime = client.realtime
    finally:
        client.stop()
    rows = np.concatenate(chunks) if chunks else np.empty((0, 4))
    busy, compute, hal, period = rows.T
    return {
        "seconds": seconds,
        "periods": len(rows),
        "rows_lost": lost,
        "realtime": realtime,
        "late_periods": late,
        "busy_us": _percentiles(busy),
        "compute_us": _percentiles(compute),
        "outside_us": _percentiles(busy - compute),
        "hal_us": _percentiles(hal),
        "period_us": _percentiles(period[1:]),
        "histogram_bin_us": COMPUTE_BIN_US,
        "histogram_p99_compute_us_bound": _histogram_p99_us(compute_counts),
        "histogram_p99_busy_us_bound": _histogram_p99_us(busy_counts),
    }


def run_loop_bench(config: Path, *, seconds: float = 20.0, periods: int = 20_000) -> dict[str, Any]:
    """Both measurements (see the module docstring) and the verdicts.

    Returns ``{"config", "sample_period_us", "targets": {"p99_compute_us", "p99_busy_us"},
    "machine": ..., "machine_paced": ..., "paced_over_target": {...}, "loop_process": ...,
    "verdicts": {...}, "passed"}``; ``paced_over_target`` says per target whether the paced
    figure exceeded it (the verdicts do not change with it: a target is the loop process's); the
    verdicts hold the loop
    process's exact (ring) p99 against the targets and fail on missing data (no rows, a NaN)."""
    if not (math.isfinite(seconds) and seconds > 0):
        raise ParameterError(f"seconds: {seconds} must be a finite number > 0")
    if periods < 1:
        raise ParameterError(f"periods: {periods} must be >= 1")
    config = Path(config).resolve()
    cfg = load_config(config)  # also refuses a bad config first
    sample_period_us = cfg.sample_period_s * 1e6
    machine = machine_figures(config, periods)
    paced = paced_figures(config, max(1, round(seconds / cfg.sample_period_s)), cfg.loop.realtime_priority)
    loop = loop_process_figures(config, seconds)
    targets = {
        "p99_compute_us": TARGET_COMPUTE_SHARE * sample_period_us,
        "p99_busy_us": TARGET_BUSY_SHARE * sample_period_us,
    }
    verdicts = {
        "p99_compute_us": loop["compute_us"]["p99"] <= targets["p99_compute_us"],
        "p99_busy_us": loop["busy_us"]["p99"] <= targets["p99_busy_us"],
        "data_complete": loop["periods"] > 0
        and loop["rows_lost"] == 0
        and not any(math.isnan(loop[key]["p99"]) for key in ("busy_us", "compute_us")),
    }
    return {
        "config": str(config),
        "sample_period_us": sample_period_us,
        "targets": targets,
        "machine": machine,
        "machine_paced": paced,
        # Whether the paced, spinning, never idle period's own p99 exceeded a target in its stretch.
        "paced_over_target": {
            "p99_compute_us": paced["compute_us"]["p99"] > targets["p99_compute_us"],
            "p99_busy_us": paced["busy_us"]["p99"] > targets["p99_busy_us"],
        },
        "loop_process": loop,
        "verdicts": verdicts,
        "passed": all(verdicts.values()),
    }


def format_loop_bench(result: dict[str, Any]) -> str:
    """A plain-text table: p50 / p99 / p99.9 / max [µs] per figure, in-process and in the loop process."""
    period_us = result["sample_period_us"]

    def cells(figures: dict[str, float]) -> str:
        return " / ".join(f"{figures[k]:7.1f}" for k in ("p50", "p99", "p999", "max"))

    machine, loop, paced = result["machine"], result["loop_process"], result["machine_paced"]
    over = result["paced_over_target"]

    def host_mark(key: str) -> str:
        target = {"busy_us": "p99_busy_us", "compute_us": "p99_compute_us"}.get(key)
        if target is None:
            return ""
        return f"  above {result['targets'][target]:g} µs with no sleep at all" if over[target] else ""

    out = [
        f"loop bench: {result['config']}, {period_us:g} µs period; p50 / p99 / p99.9 / max [µs]",
        f"in this process, Machine.cycle back to back ({machine['periods']} periods, warm caches):",
        *(
            f"  {label:<30} {cells(machine[key])}"
            for key, label in (
                ("busy_us", "busy (without the HAL)"),
                ("compute_us", "compute (estimate + step)"),
                ("outside_us", "outside (busy - compute)"),
                ("hal_us", "HAL (sim plant)"),
            )
        ),
        f"in this process, paced at the loop's rate by spinning ({paced['periods']} periods, real-time "
        f"priority: {'yes' if paced['realtime'] else 'NO'}; what the host adds to a warm period):",
        *(
            f"  {label:<30} {cells(paced[key])}{host_mark(key)}"
            for key, label in (
                ("busy_us", "busy (without the HAL)"),
                ("compute_us", "compute (estimate + step)"),
                ("outside_us", "outside (busy - compute)"),
                ("hal_us", "HAL (sim plant)"),
            )
        ),
        f"the loop process ({loop['periods']} periods in {loop['seconds']:g} s, "
        f"real-time priority: {'yes' if loop['realtime'] else 'NO'}, late periods {loop['late_periods']}):",
    ]
    verdicts, targets = result["verdicts"], result["targets"]
    for key, label, verdict in (
        ("busy_us", "busy (without the HAL)", "p99_busy_us"),
        ("compute_us", "compute (estimate + step)", "p99_compute_us"),
        ("outside_us", "outside (busy - compute)", ""),
        ("hal_us", "HAL (sim plant)", ""),
        ("period_us", "period", ""),
    ):
        mark = ""
        if verdict:
            mark = f"  p99 ≤ {targets[verdict]:g} µs {'pass' if verdicts[verdict] else 'FAIL'}"
        out.append(f"  {label:<30} {cells(loop[key])}{mark}")
    out.append(
        f"  status histograms ({loop['histogram_bin_us']:g} µs bins): p99 compute ≤ "
        f"{loop['histogram_p99_compute_us_bound']:g} µs, busy ≤ {loop['histogram_p99_busy_us_bound']:g} µs"
    )
    out.append(
        "all targets met" if result["passed"] else "FAILED: " + ", ".join(k for k, v in verdicts.items() if not v)
    )
    return "\n".join(out)
