"""The service benchmark's figures and verdicts: from histogram snapshots and client logs to numbers.

The loop's period, compute and busy histograms are read (cumulative) at each segment's start and
end (:class:`Snapshot`); a condition's figures are the sums over its segments' differences
(:func:`phase_figures`), and :func:`phase_verdicts` holds them against the targets below.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from server.bench.latency import steal_share
from server.bench.launcher import ServiceBenchError

TARGET_JITTER_US = 50.0
"""p99 of |period − sample period| may be at most this [µs] (5 % of 1 ms)."""
TARGET_LATE_SHARE = 0.001
"""At most this share of periods may exceed 1.5 sample periods (0.1 %)."""
TARGET_COMPUTE_US = 20.0
"""p99 of one cycle's compute time (velocity estimate and controller step) may be at most this [µs]
(2 % of 1 ms; issue 13, with the compiled kernel: 10 % before)."""
TARGET_BUSY_US = 50.0
"""p99 of one cycle's busy time without the HAL (all of the loop's own work in the period) may be
at most this [µs] (5 % of 1 ms)."""
TARGET_STATE_P99_MS = 10.0
"""p99 latency of ``GET /api/state`` may be at most this [ms]."""
TARGET_OTHER_P99_MS = 100.0
"""p99 latency of every other endpoint of the load (each one's own p99) may be at most this [ms]."""
TARGET_SCENE_HZ = 25.0
"""With the console open, the browser's scene must update at least this often [Hz]."""
TARGET_PLOT_HZ = 10.0
"""... and its plots redraw at least this often [Hz]."""
TARGET_ACHIEVED_SHARE = 0.95
"""The load actually served, and the telemetry each WebSocket client received, must reach at least
this share of what was offered (requests/s) or subscribed (messages/s): a server that keeps its
latency low by answering fewer requests, or a stream that thins out under load, has not met the
load it was given."""

TARGET_LATE_OVER_PROBE = 0.0005
"""The loop's late periods (its own count, over its cycles) may exceed the bare-loop probe's share
in the same run by at most this (0.05 percentage points): the loop is judged by what it adds over
the platform (:mod:`server.bench.latency`)."""

LATE_FACTOR = 1.5
"""A period longer than this many sample periods is late (the loop's own definition)."""
STATE_WINDOW_S = 5.0
"""``/api/state``'s loop figures cover the last this many seconds of ring rows [s]."""


# ---- what was recorded ------------------------------------------------------------------


@dataclass
class Snapshot:
    """The loop's counters at one instant: the period histogram and the loop block of /api/state."""

    t: float
    client_cpu_s: float
    server_cpu_s: float
    loop_cpu_s: float
    edges_s: list[float]
    cumulative: list[int]
    compute_edges_s: list[float]
    compute_cumulative: list[int]
    busy_edges_s: list[float]
    busy_cumulative: list[int]
    cycles: int
    late: int
    loop: dict[str, Any]
    steal_s: float
    """The hypervisor's steal time so far [s], summed over the CPUs (:func:`server.bench.latency.host_steal_s`)."""


@dataclass
class PhaseLog:
    """What the clients saw during one phase."""

    latencies_s: dict[str, list[float]] = field(default_factory=dict)
    samples: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    requests: dict[str, int] = field(default_factory=dict)
    failed: int = 0
    failures: dict[str, int] = field(default_factory=dict)
    """Failed requests by path and cause (exception name or HTTP status)."""
    dropped: int = 0
    ws_messages: list[int] = field(default_factory=list)
    ws_errors: int = 0
    moves_queued: int = 0
    moves_refused: int = 0
    segment_start: float = 0.0
    """When the phase's current segment began (perf_counter [s]); samples are timed from it."""


Phase = tuple[Snapshot, Snapshot]
"""A phase's snapshots at its start and its end."""

# ---- the histogram ----------------------------------------------------------------------


def histogram_quantile_bound(edges_s: list[float], counts: list[int], q: float) -> float:
    """An upper bound [s] of the q-quantile (0-1) of a histogram's values: the upper edge of the
    bucket where the cumulative share first reaches ``q`` (``inf`` in the open last bucket, ``nan``
    if empty).  ``counts`` are per bucket, not cumulative."""
    total = sum(counts)
    if total == 0:
        return math.nan
    covered = 0
    for edge, n in zip(edges_s, counts, strict=True):
        covered += n
        if covered >= q * total:
            return edge
    return edges_s[-1]


def histogram_figures(edges_s: list[float], counts: list[int], period_s: float) -> dict[str, float]:
    """Figures of one phase's period histogram (per-bucket counts, not cumulative).

    ``edges_s`` are the buckets' upper edges [s] (the first bucket starts at 0, the last may end at
    ``inf``).  Returns ``periods`` (the count), ``p99_abs_dev_us_bound`` — the smallest d [µs]
    such that at least 99 % of the periods lie in buckets wholly within ±d of ``period_s``, an
    upper bound of the true p99 of |period − period_s| (``inf`` if it falls in the open last
    bucket, ``nan`` if there are no periods) — and ``late`` / ``late_share``, the periods in
    buckets whose lower edge is at least 1.5 × ``period_s`` (count, share of all).
    """
    total = int(sum(counts))
    lows = [0.0, *edges_s[:-1]]
    # Each bucket at its edge farthest from the period: every period in it is at most that far off.
    # Rounded to 1 ns: the edges are printed in seconds with 6 decimals, and without rounding a
    # bucket 950-1000 µs would come out 50.00000000000004 µs off and fail a 50 µs target.
    worst_us = [
        round(max(abs(lo - period_s), abs(hi - period_s)) * 1e6, 3) for lo, hi in zip(lows, edges_s, strict=True)
    ]
    late = int(sum(n for lo, n in zip(lows, counts, strict=True) if lo >= LATE_FACTOR * period_s - 1e-12))
    bound = math.nan
    if total > 0:
        covered = 0
        for dev, n in sorted(zip(worst_us, counts, strict=True)):
            covered += n
            if covered >= 0.99 * total:
                bound = dev
                break
    return {
        "periods": float(total),
        "p99_abs_dev_us_bound": bound,
        "late": float(late),
        "late_share": late / total if total else math.nan,
    }


def percentile_ms(latencies_s: list[float], q: float) -> float:
    """The q-th percentile of latencies given in seconds, in ms (``nan`` if there are none)."""
    return float(np.percentile(latencies_s, q)) * 1e3 if latencies_s else math.nan


# ---- the figures ------------------------------------------------------------------------


def delta_quantile(edges_s: list[float], before: list[int], after: list[int], q: float) -> float:
    """The q-quantile bound [s] of what a cumulative histogram gained between two reads."""
    gained = np.diff(np.asarray(after, dtype=np.int64) - np.asarray(before, dtype=np.int64), prepend=0)
    return histogram_quantile_bound(edges_s, [int(n) for n in gained], q)


def sum_segments(segments: list[Phase]) -> tuple[Snapshot, Snapshot]:
    """One (start, end) pair whose differences are the sums over the segments' differences."""
    first = segments[0][0]
    for a, b in segments:
        if (a.edges_s, a.compute_edges_s, a.busy_edges_s) != (
            b.edges_s,
            b.compute_edges_s,
            b.busy_edges_s,
        ) or a.edges_s != first.edges_s:
            raise ServiceBenchError("metrics: a histogram's buckets changed during the run")

    def total(get: Callable[[Snapshot], Any]) -> Any:
        return sum(
            (np.asarray(get(b), dtype=np.float64) - np.asarray(get(a), dtype=np.float64) for a, b in segments),
            np.float64(0.0),
        )

    zero = Snapshot(
        0.0,
        0.0,
        0.0,
        0.0,
        first.edges_s,
        [0] * len(first.edges_s),
        first.compute_edges_s,
        [0] * len(first.compute_edges_s),
        first.busy_edges_s,
        [0] * len(first.busy_edges_s),
        0,
        0,
        {"overruns": 0},
        0.0,
    )
    summed = Snapshot(
        float(total(lambda s: s.t)),
        float(total(lambda s: s.client_cpu_s)),
        float(total(lambda s: s.server_cpu_s)),
        float(total(lambda s: s.loop_cpu_s)),
        first.edges_s,
        [int(n) for n in total(lambda s: s.cumulative)],
        first.compute_edges_s,
        [int(n) for n in total(lambda s: s.compute_cumulative)],
        first.busy_edges_s,
        [int(n) for n in total(lambda s: s.busy_cumulative)],
        int(total(lambda s: s.cycles)),
        int(total(lambda s: s.late)),
        {"overruns": int(total(lambda s: int(s.loop.get("overruns", 0))))},
        float(total(lambda s: s.steal_s)),
    )
    return zero, summed


def phase_figures(
    segments: list[Phase], log: PhaseLog, period_s: float, *, rate_rps: float | None, ws_rate_hz: float | None
) -> dict[str, Any]:
    """The figures of one condition, summed over its segments' snapshots, and what the clients saw."""
    a, b = sum_segments(segments)
    cumulative = np.asarray(b.cumulative, dtype=np.int64) - np.asarray(a.cumulative, dtype=np.int64)
    per_bucket = [int(n) for n in np.diff(cumulative, prepend=0)]
    hist = histogram_figures(a.edges_s, per_bucket, period_s)
    compute_p99_bound_s = delta_quantile(a.compute_edges_s, a.compute_cumulative, b.compute_cumulative, 0.99)
    busy_p99_bound_s = delta_quantile(a.busy_edges_s, a.busy_cumulative, b.busy_cumulative, 0.99)
    compute_p50_bound_s = delta_quantile(a.compute_edges_s, a.compute_cumulative, b.compute_cumulative, 0.5)
    busy_p50_bound_s = delta_quantile(a.busy_edges_s, a.busy_cumulative, b.busy_cumulative, 0.5)
    duration_s = b.t - a.t
    # Samples whose 5 s window lies wholly inside their segment, when segments are long enough
    # to have any; otherwise every sample (its window then reaches back into what came before).
    clean = [loop for offset, loop in log.samples if offset >= STATE_WINDOW_S]
    used = clean or [loop for _, loop in log.samples]
    completed = sum(log.requests.values())
    state = log.latencies_s.get("/api/state", [])
    # The other endpoints of the load, each judged by its own p99: the worst one is the figure.
    others = {path: percentile_ms(lat, 99.0) for path, lat in log.latencies_s.items() if path != "/api/state"}
    worst = max(others, key=lambda path: others[path], default=None)
    ws = log.ws_messages
    return {
        "duration_s": duration_s,
        "cycles": b.cycles - a.cycles,
        "loop_rate_hz": (b.cycles - a.cycles) / duration_s,
        "histogram_periods": int(hist["periods"]),
        "p99_abs_period_dev_us_bound": hist["p99_abs_dev_us_bound"],
        "periods_over_1_5ms": int(hist["late"]),
        "share_over_1_5ms": hist["late_share"],
        "late_periods": b.late - a.late,
        "overruns": int(b.loop.get("overruns", 0)) - int(a.loop.get("overruns", 0)),
        "sampled_p99_jitter_us_max": max((float(s["p99_jitter_us"]) for s in used), default=math.nan),
        "p99_compute_us_bound": compute_p99_bound_s * 1e6,
        "p99_busy_us_bound": busy_p99_bound_s * 1e6,
        "p50_compute_us_bound": compute_p50_bound_s * 1e6,
        "p50_busy_us_bound": busy_p50_bound_s * 1e6,
        # The compute and busy histograms' bin width [µs] (their first bucket's upper edge): the bounds' resolution.
        "compute_bin_us": a.compute_edges_s[0] * 1e6 if a.compute_edges_s else math.nan,
        "sampled_p99_busy_us_max": max((float(s.get("p99_busy_us", math.nan)) for s in used), default=math.nan),
        "sampled_p99_hal_us_max": max((float(s.get("p99_hal_us", math.nan)) for s in used), default=math.nan),
        "sampled_p99_compute_us_max": max((float(s["p99_compute_us"]) for s in used), default=math.nan),
        "state_samples": len(used),
        "state_samples_window_inside_phase": bool(clean),
        "state_requests": len(state),
        "state_p50_ms": percentile_ms(state, 50.0),
        "state_p99_ms": percentile_ms(state, 99.0),
        "state_max_ms": max(state) * 1e3 if state else math.nan,
        "other_p99_ms_max": others[worst] if worst is not None else math.nan,
        "other_p99_worst_path": worst,
        "latency_ms": {
            path: {"n": len(lat), "p50": percentile_ms(lat, 50.0), "p99": percentile_ms(lat, 99.0)}
            for path, lat in sorted(log.latencies_s.items())
        },
        "requests": dict(log.requests),
        "requests_completed": completed,
        "requests_failed": log.failed,
        "failures": dict(log.failures),
        "requests_dropped": log.dropped,
        "target_rps": rate_rps,
        "achieved_rps": completed / duration_s,
        "ws_clients": len(ws),
        "ws_target_hz": ws_rate_hz,
        "ws_messages": int(sum(ws)),
        "ws_messages_per_s_per_client": [n / duration_s for n in ws],
        "ws_errors": log.ws_errors,
        "moves_queued": log.moves_queued,
        "moves_refused": log.moves_refused,
        # Shares of one core: the bench client (this process, all threads), the server's API
        # processes (uvicorn and its threads, and the state server on its port) and its loop
        # process (which spins out each period's end).
        "client_cpu_share": (b.client_cpu_s - a.client_cpu_s) / duration_s,
        "server_api_cpu_share": (b.server_cpu_s - a.server_cpu_s) / duration_s,
        "loop_cpu_share": (b.loop_cpu_s - a.loop_cpu_s) / duration_s,
        # What the hypervisor took from this machine's CPUs meanwhile, a share of all of them: the
        # host's part in the loop's late and long periods, measured while they happened (the
        # bare-loop probe runs before and after, and the host's load comes and goes in between).
        "host_steal_share": steal_share(b.steal_s - a.steal_s, duration_s),
    }


def loaded_condition(phase: dict[str, Any]) -> bool:
    """Whether the paced load ran in this condition (its figures were taken with a WebSocket rate:
    the unloaded conditions have none)."""
    return phase.get("ws_target_hz") is not None


def probe_figures(phase: dict[str, Any], probe: dict[str, Any] | None) -> None:
    """Put the bare-loop probe's figures beside one phase's loop figures (in place).

    Adds ``loop_late_share`` (the loop's late-period counter over its cycles in the phase),
    ``probe_late_share``, ``probe_p99_jitter_us``, ``probe_host_steal_share``, ``probe_periods`` and
    ``loop_late_share_over_probe`` (the difference); NaN where there is no probe, which fails
    the verdict (a missing probe is not a quiet host)."""
    cycles = phase.get("cycles", 0)
    phase["loop_late_share"] = phase["late_periods"] / cycles if cycles > 0 else math.nan
    probe = probe or {}
    phase["probe_periods"] = int(probe.get("periods", 0))
    for key in ("late_share", "p99_jitter_us", "host_steal_share"):
        value = probe.get(key)
        phase[f"probe_{key}"] = float(value) if isinstance(value, int | float) and phase["probe_periods"] else math.nan
    phase["loop_late_share_over_probe"] = phase["loop_late_share"] - phase["probe_late_share"]


def missing_figures(phase: dict[str, Any]) -> list[str]:
    """The figures a verdict needs that one phase does not have: ``nan`` (nothing was measured) or a
    count of zero where something must have been counted.  ``inf`` is a measurement (a value in the
    histogram's open last bucket), not a gap."""
    must_count = ("duration_s", "cycles", "histogram_periods", "state_requests", "state_samples")
    must_measure: tuple[str, ...] = (
        "p99_abs_period_dev_us_bound",
        "sampled_p99_jitter_us_max",
        "share_over_1_5ms",
        "p99_compute_us_bound",
        "p99_busy_us_bound",
        "state_p99_ms",
        "achieved_rps",
    )
    if loaded_condition(phase):
        must_measure = (*must_measure, "other_p99_ms_max")
    # Judged against the probe only where the run put one beside it (every run of the bench does).
    platform = ("loop_late_share", "probe_late_share")
    browser = ("browser_scene_hz_min", "browser_plot_redraw_hz_min")
    missing = [key for key in must_count if not phase.get(key, 0) > 0]
    missing += [
        key
        for key in (*must_measure, *(k for k in (*platform, *browser) if k in phase))
        if not isinstance(phase.get(key), int | float) or math.isnan(phase[key])
    ]
    if phase.get("ws_target_hz") is not None and phase.get("ws_clients", 0) > 0:
        rates = phase.get("ws_messages_per_s_per_client", [])
        if len(rates) != phase["ws_clients"] or any(math.isnan(r) for r in rates):
            missing.append("ws_messages_per_s_per_client")
    return missing


def phase_verdicts(phase: dict[str, Any]) -> dict[str, bool]:
    """Whether each target was met in one phase (a ``nan`` figure fails, as nothing was shown).

    Where the paced load ran, every other endpoint's p99 must be within :data:`TARGET_OTHER_P99_MS`
    too.  Besides the timing targets, the phase must have carried the load it was offered: no request
    failed or was dropped, at least :data:`TARGET_ACHIEVED_SHARE` of the offered request rate was
    served, every move queued was accepted, and (where WebSocket clients ran) each of them received
    at least that share of its subscribed rate without an error; and every figure a verdict needs
    was measured (``data_complete``, see :func:`missing_figures`).  The loop's late periods are
    judged against the bare-loop probe's in the same run (:func:`probe_figures`): at most
    :data:`TARGET_LATE_OVER_PROBE` more, and no probe fails it.
    """
    browser = {}
    if "browser_scene_hz_min" in phase:
        browser = {
            "browser_scene_hz_min": phase["browser_scene_hz_min"] >= TARGET_SCENE_HZ,
            "browser_plot_redraw_hz_min": phase["browser_plot_redraw_hz_min"] >= TARGET_PLOT_HZ,
        }
    ws = {}
    if phase["ws_target_hz"] is not None and phase["ws_clients"] > 0:
        floor_hz = TARGET_ACHIEVED_SHARE * phase["ws_target_hz"]
        rates = phase["ws_messages_per_s_per_client"]
        ws = {
            "ws_messages_per_s_per_client": len(rates) == phase["ws_clients"] and all(r >= floor_hz for r in rates),
            "ws_errors": phase["ws_errors"] == 0,
        }
    other = {}
    if loaded_condition(phase):
        # nan (no other endpoint answered) fails here too, and in data_complete.
        other = {"other_p99_ms_max": phase.get("other_p99_ms_max", math.nan) <= TARGET_OTHER_P99_MS}
    return {
        **browser,
        "p99_abs_period_dev_us_bound": phase["p99_abs_period_dev_us_bound"] <= TARGET_JITTER_US,
        "sampled_p99_jitter_us_max": phase["sampled_p99_jitter_us_max"] <= TARGET_JITTER_US,
        "share_over_1_5ms": phase["share_over_1_5ms"] <= TARGET_LATE_SHARE,
        "p99_compute_us_bound": phase["p99_compute_us_bound"] <= TARGET_COMPUTE_US,
        "p99_busy_us_bound": phase.get("p99_busy_us_bound", math.nan) <= TARGET_BUSY_US,
        "state_p99_ms": phase["state_p99_ms"] <= TARGET_STATE_P99_MS,
        **other,
        "requests_failed": phase["requests_failed"] == 0,
        "requests_dropped": phase["requests_dropped"] == 0,
        "achieved_rps": phase["achieved_rps"] >= TARGET_ACHIEVED_SHARE * phase["target_rps"],
        **ws,
        "moves_refused": phase["moves_queued"] > 0 and phase["moves_refused"] == 0,
        # NaN (no probe, no cycles) compares false: a missing probe fails this verdict.
        "loop_late_share_over_probe": phase.get("loop_late_share", math.nan)
        <= phase.get("probe_late_share", math.nan) + TARGET_LATE_OVER_PROBE,
        "data_complete": not missing_figures(phase),
    }
