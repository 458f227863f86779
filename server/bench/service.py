"""The service benchmark: the real ``arcsync serve`` process, unloaded and then under API load.

One server is started (``python -m server.cli serve`` on a copy of the config in a temporary
directory, so its database lands there and never in the repository), the machine is enabled,
and two conditions of ``seconds`` each run in that same server, alternating in segments of
about 10 s (unloaded, loaded, unloaded, ...) so that other work on this shared machine, which
comes and goes, falls on both alike rather than on whichever ran during a noisy minute:

1. **unloaded** — a 30 mm move is queued every 1.5 s, alternating targets 30 mm and 0 mm, so the
   loop is moving the whole time; ``GET /api/state`` is polled at 20 Hz for a latency baseline.
2. **loaded** — the same moves, plus a paced client making ``rate_rps`` requests per second spread
   round-robin over ``GET /api/state``, ``/api/telemetry?seconds=1``, ``/api/moves``,
   ``/api/runs``, ``/api/events`` and ``/metrics``, and ``ws_clients`` WebSocket clients
   subscribed to the telemetry stream at ``ws_rate_hz`` and reading continuously.

The loop figures come from the loop's whole history, not the 5 s window of ``/api/state``: the
Prometheus histogram ``arcsync_loop_period_seconds`` (cumulative counts, 50 µs buckets) is read at
each phase boundary and the difference is that phase's period histogram.  From it:

- p99 of |period − 1 ms| as an **upper bound** at bucket resolution (each bucket counts at its
  edge farthest from 1 ms, so a period in 950-1050 µs counts as 50 µs off);
- the share of periods above 1.5 ms (buckets whose lower edge is ≥ 1.5 ms, over all);
- the ``arcsync_loop_late_periods_total`` difference (the loop's own count of the same thing).

The controller's compute time (velocity estimate and controller step) and the loop's busy time
(all of its work in the period without the time inside the HAL, which on the sim HAL is the
simulated plant) come the same way from ``arcsync_loop_compute_seconds`` and
``arcsync_loop_busy_seconds`` (2 µs buckets to 200 µs, the last open).  Because the histograms
have bucket resolution only, ``/api/state`` is also sampled once a second and the maximum of its
``loop.p99_jitter_us``, ``loop.p99_compute_us``, ``loop.p99_busy_us`` and ``loop.p99_hal_us``
(each a p99 over the last ≤ 5 s of ring rows) is reported per phase.

The load goes through :class:`server.bench.http_probe.GetPool`, a lean keep-alive client: httpx at
200 requests/s took most of a core here and so starved the server it was measuring.

The host's own share of those figures is measured in the same run by the bare-loop probe
(:mod:`server.bench.latency`: the loop's own timing and scheduling with no work, in a process of
its own), for half of ``probe_seconds`` right before the server starts and half right after it
stops, so that it never competes with the loop and brackets the run on a host whose load comes
and goes.  Its figures are printed beside the loop's, pooled over both halves.  On a host whose
noise comes and goes by the minute, a few seconds of probe can miss what the phases met, so the
share of the CPUs the hypervisor stole (``/proc/stat``) is printed for the probe and for each
phase, measured while each ran.

Targets (the period is 1 ms): p99 |period − 1 ms| ≤ 50 µs (5 %), periods > 1.5 ms ≤ 0.1 %,
the loop's late periods no more than the probe's + 0.05 percentage points, compute p99 ≤ 20 µs
(2 %), busy p99 ≤ 50 µs (5 %), ``GET /api/state`` p99 ≤ 10 ms, and under load every other endpoint's
p99 ≤ 100 ms.  Latencies are measured by the
client, from sending the request to having read the whole response, so they include the
client's own scheduling delay; on a shared machine that makes them an upper bound too.
"""

from __future__ import annotations

import asyncio
import functools
import math
import os
import secrets
import tempfile
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, TypeVar

import httpx
import numpy as np
from prometheus_client.metrics_core import Metric
from prometheus_client.parser import text_string_to_metric_families

from arcsync_core.errors import ParameterError
from server.bench.latency import MIN_SECONDS as MIN_PROBE_SECONDS
from server.bench.latency import (
    ProbeError,
    ProbeRun,
    host_load,
    host_steal_s,
    is_probe_process,
    run_probe,
    steal_share,
    summarise_probe,
)
from server.bench.launcher import (
    ServiceBenchError,
    copy_config,
    log_tail,
    start_server,
    stop_server,
    wait_healthy,
    wait_start_probe,
)
from server.bench.service_figures import (
    TARGET_ACHIEVED_SHARE,
    TARGET_BUSY_US,
    TARGET_COMPUTE_US,
    TARGET_JITTER_US,
    TARGET_LATE_OVER_PROBE,
    TARGET_LATE_SHARE,
    TARGET_OTHER_P99_MS,
    TARGET_PLOT_HZ,
    TARGET_SCENE_HZ,
    TARGET_STATE_P99_MS,
    Snapshot,
    histogram_figures,
    histogram_quantile_bound,
    missing_figures,
    phase_figures,
    phase_verdicts,
    probe_figures,
)
from server.bench.service_load import (
    BASELINE_POLL_HZ,
    child_pids,
    listening_pids,
    process_cpu_s,
    run_segments,
)
from server.bench.service_table import format_service_bench
from server.config import load_config

T = TypeVar("T")

PROBE_SECONDS = 6.0
"""The bare-loop probe's default length [s], half before the server starts and half after it stops."""

__all__ = [
    "TARGET_ACHIEVED_SHARE",
    "TARGET_OTHER_P99_MS",
    "TARGET_STATE_P99_MS",
    "ServiceBenchError",
    "format_service_bench",
    "histogram_figures",
    "histogram_quantile_bound",
    "missing_figures",
    "parse_counter",
    "parse_histogram",
    "phase_verdicts",
    "run_service_bench",
]


# ---- the histogram ----------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _metric_families(metrics_text: str) -> dict[str, Metric]:
    """The metric families of one ``/metrics`` text by name (a counter's without its ``_total``).

    Cached for the last text: each snapshot reads five figures from the same one.
    """
    try:
        return {family.name: family for family in text_string_to_metric_families(metrics_text)}
    except ValueError as exc:
        raise ServiceBenchError(f"metrics: /metrics is not Prometheus text: {exc}") from exc


def parse_histogram(metrics_text: str, name: str = "arcsync_loop_period_seconds") -> tuple[list[float], list[int]]:
    """One histogram in Prometheus text: (upper edges [s], cumulative counts), sorted by edge.

    The last edge is ``inf`` (the ``+Inf`` bucket).  Raises :class:`ServiceBenchError` if the text
    has no such histogram.
    """
    family = _metric_families(metrics_text).get(name)
    samples = family.samples if family is not None and family.type == "histogram" else []
    pairs = sorted((float(s.labels["le"]), int(s.value)) for s in samples if s.name == f"{name}_bucket")
    if not pairs:
        raise ServiceBenchError(f"metrics: no {name} histogram in /metrics")
    return [le for le, _ in pairs], [n for _, n in pairs]


def parse_counter(metrics_text: str, name: str) -> int:
    """The value of one unlabelled counter in Prometheus text (``name`` with its ``_total``)."""
    for family in _metric_families(metrics_text).values():
        for sample in family.samples:
            if sample.name == name and not sample.labels:
                return int(sample.value)
    raise ServiceBenchError(f"metrics: no {name} in /metrics")


async def _snapshot(client: httpx.AsyncClient, api_pids: list[int], loop_pids: list[int]) -> Snapshot:
    metrics, state = await asyncio.gather(client.get("/metrics"), client.get("/api/state"))
    metrics.raise_for_status()
    state.raise_for_status()
    edges, cumulative = parse_histogram(metrics.text)
    compute_edges, compute_cumulative = parse_histogram(metrics.text, "arcsync_loop_compute_seconds")
    busy_edges, busy_cumulative = parse_histogram(metrics.text, "arcsync_loop_busy_seconds")
    loop_cpu_s = sum(process_cpu_s(p) for p in loop_pids) if loop_pids else math.nan
    return Snapshot(
        time.perf_counter(),
        time.process_time(),
        sum(process_cpu_s(p) for p in api_pids),
        loop_cpu_s,
        edges,
        cumulative,
        compute_edges,
        compute_cumulative,
        busy_edges,
        busy_cumulative,
        parse_counter(metrics.text, "arcsync_loop_cycles_total"),
        parse_counter(metrics.text, "arcsync_loop_late_periods_total"),
        dict(state.json()["loop"]),
        host_steal_s(),
    )


FRAME_FAILURE = "publishing a frame failed"
"""What the console logs when one of its frames raised (``server.console.console``)."""


def run_service_bench(
    config: Path,
    *,
    seconds: float = 60.0,
    rate_rps: float = 200.0,
    ws_clients: int = 2,
    ws_rate_hz: float = 50.0,
    browser: bool = False,
    probe_seconds: float = PROBE_SECONDS,
) -> dict[str, Any]:
    """Start the server on ``config``, run the unloaded and the loaded phase, stop it; the figures.

    With ``browser``, a third condition runs in the same rotation: the loaded one with the
    console open in Chromium, with the rates the browser sees (:mod:`server.bench.browser`).

    ``seconds`` is each phase's length [s], ``rate_rps`` the load client's offered rate
    [requests/s], ``ws_clients`` the WebSocket clients and ``ws_rate_hz`` their subscribed rate
    [Hz].  ``probe_seconds`` [s] is the bare-loop probe's length, half before the server starts
    and half after it stops.  Returns ``{"config", "seconds", "rate_rps", "ws_clients",
    "ws_rate_hz", "sample_period_us", "realtime", "targets", "probe", "phases": {"unloaded": ...,
    "loaded": ...}, "verdicts": {...}, "passed"}`` (:func:`phase_verdicts` per phase; ``passed`` if
    all hold) with the per-phase figures of :func:`phase_figures` and :func:`probe_figures`
    (units in the key names: ``_us``, ``_ms``, ``_s``, ``_hz``, ``_rps``), ``probe`` the probe's
    pooled figures (:func:`server.bench.latency.summarise_probe`) with ``before`` and ``after``, each
    half's, and ``host_steal_share`` (the share of the CPUs the hypervisor stole while it ran).
    The server is always stopped, and its temporary directory removed, whatever happens.
    """
    for name, value in (("seconds", seconds), ("rate_rps", rate_rps), ("ws_rate_hz", ws_rate_hz)):
        if not (math.isfinite(value) and value > 0):
            raise ParameterError(f"{name}: {value} must be a finite number > 0")
    if not 1.0 <= ws_rate_hz <= 100.0:
        raise ParameterError(f"ws_rate_hz: {ws_rate_hz} must be in [1, 100] (the server's subscription bound)")
    if ws_clients < 0:
        raise ParameterError(f"ws_clients: {ws_clients} must be >= 0")
    if not (math.isfinite(probe_seconds) and 2 * MIN_PROBE_SECONDS <= probe_seconds <= 600.0):
        raise ParameterError(f"probe_seconds: {probe_seconds} must be in [{2 * MIN_PROBE_SECONDS:g}, 600]")
    config = Path(config).resolve()
    cfg = load_config(config)  # also refuses a bad config before anything starts
    period_s = cfg.sample_period_s
    priority = cfg.loop.realtime_priority
    # Alone on the host's side of the machine: no server (no loop) runs during either half.
    probe_before, steal_before = _stealing(lambda: _probe_or_error(period_s, probe_seconds / 2, priority))
    token = secrets.token_urlsafe(24)
    with tempfile.TemporaryDirectory(prefix="arcsync-bench-") as tmp:
        workdir = Path(tmp)
        # On a copy whose database lives in the temporary folder, never in the repository.
        server = start_server(copy_config(config, workdir), token, log_path=workdir / "server.log")
        proc = server.proc
        try:
            wait_healthy(server)
            wait_start_probe(server)  # the server's own 1 s probe of the host spins at the loop's priority
            # The loop process is spawned by the lifespan; its CPU use shows how much of the
            # machine the real-time spin leaves to everything else.  The server's start-up probe of
            # the host (server.bench.latency) is a child too, for a second.  The state server (the
            # process listening on the API's port) is the API's: counted with the API process.
            children = [pid for pid in child_pids(proc.pid) if not is_probe_process(pid)]
            front = listening_pids(server.port, children)
            loop_pids = [p for p in children if p not in front]
            api_pids = [proc.pid, *front]
            load_start = host_load()
            try:

                def snapshot(client: httpx.AsyncClient) -> Awaitable[Snapshot]:
                    return _snapshot(client, api_pids, loop_pids)

                run = asyncio.run(
                    run_segments(server.url, snapshot, token, seconds, rate_rps, ws_clients, ws_rate_hz, browser)
                )
            except (httpx.HTTPError, KeyError, ValueError) as exc:
                raise ServiceBenchError(f"server: {exc!r}\n{log_tail(server.log_path)}") from exc
            load_end = host_load()
        finally:
            stop_server(server)
        # Read before the folder goes: a console frame that raised is logged, not counted anywhere else.
        frame_failures = server.log_path.read_text(errors="replace").count(FRAME_FAILURE)
    probe_after, steal_after = _stealing(lambda: _probe_or_error(period_s, probe_seconds / 2, priority))
    probe = _pooled_probe(probe_before, probe_after, period_s, priority)
    probe["seconds"] = probe_seconds
    # Beside each phase's own (host_steal_share): whether the probe saw the host that the loop did.
    probe["host_steal_share"] = steal_share(steal_before[0] + steal_after[0], steal_before[1] + steal_after[1])
    segments, logs = run["segments"], run["logs"]
    phases: dict[str, dict[str, Any]] = {
        "unloaded": phase_figures(
            segments["unloaded"], logs["unloaded"], period_s, rate_rps=BASELINE_POLL_HZ, ws_rate_hz=None
        ),
        "loaded": phase_figures(segments["loaded"], logs["loaded"], period_s, rate_rps=rate_rps, ws_rate_hz=ws_rate_hz),
    }
    if browser:
        for name, loaded_too in (("console", False), ("loaded+console", True)):
            figures = phase_figures(
                segments[name],
                logs[name],
                period_s,
                rate_rps=rate_rps if loaded_too else BASELINE_POLL_HZ,
                ws_rate_hz=ws_rate_hz if loaded_too else None,
            )
            rates = run["browser_rates"][name]
            for key in ("viser_messages_hz", "render_fps", "scene_hz", "plot_redraw_hz"):
                # The slowest segment: the browser must hold the rate throughout, not on average.
                figures[f"browser_{key}_min"] = min(r[key] for r in rates)
            phases[name] = figures
    for figures in phases.values():
        figures["segments"] = len(segments["unloaded"])
        probe_figures(figures, probe)
    all_pairs = [s for name in phases for pair in segments[name] for s in pair]
    verdicts = {name: phase_verdicts(figures) for name, figures in phases.items()}
    return {
        "config": str(config),
        "seconds": seconds,
        "rate_rps": rate_rps,
        "ws_clients": ws_clients,
        "ws_rate_hz": ws_rate_hz,
        "sample_period_us": period_s * 1e6,
        # The machine is shared: other work running alongside shows in the load average.
        "host": {"cpus": os.cpu_count(), "loadavg_start": load_start, "loadavg_end": load_end},
        # Read at every boundary: the flag is set once at loop start, so any False means none was granted.
        "realtime": all(bool(s.loop.get("realtime")) for s in all_pairs),
        "targets": {
            "p99_abs_period_dev_us": TARGET_JITTER_US,
            "share_over_1_5ms": TARGET_LATE_SHARE,
            "p99_compute_us": TARGET_COMPUTE_US,
            "p99_busy_us": TARGET_BUSY_US,
            "state_p99_ms": TARGET_STATE_P99_MS,
            "other_p99_ms": TARGET_OTHER_P99_MS,
            "browser_scene_hz": TARGET_SCENE_HZ,
            "browser_plot_hz": TARGET_PLOT_HZ,
            "achieved_share_of_offered": TARGET_ACHIEVED_SHARE,
            "late_share_over_probe": TARGET_LATE_OVER_PROBE,
        },
        "probe": probe,
        "phases": phases,
        "verdicts": verdicts,
        "frame_failures": frame_failures,
        # The one answer: every target of every condition met, with the load that was offered, and
        # no console frame that raised.
        "passed": all(all(v.values()) for v in verdicts.values()) and frame_failures == 0,
    }


def _stealing(run: Callable[[], T]) -> tuple[T, tuple[float, float]]:
    """``run()``'s result, with (the hypervisor's steal meanwhile [s], summed over the CPUs; the
    wall time it took [s])."""
    steal_s, start_s = host_steal_s(), time.perf_counter()
    result = run()
    return result, (host_steal_s() - steal_s, time.perf_counter() - start_s)


def _probe_or_error(period_s: float, seconds: float, priority: int) -> ProbeRun | str:
    """One half of the bare-loop probe, or why it failed (the late-period verdict then fails)."""
    try:
        return run_probe(period_s, seconds, priority)
    except ProbeError as exc:
        return str(exc)


def _pooled_probe(before: ProbeRun | str, after: ProbeRun | str, period_s: float, priority: int) -> dict[str, Any]:
    """The probe's figures pooled over the halves that ran, with each half's (``before``, ``after``)
    and ``errors`` (why a half did not run); no half at all: no periods, NaN figures."""
    halves = {"before": before, "after": after}
    ran = [run for run in halves.values() if isinstance(run, ProbeRun)]
    empty = ProbeRun(period_s, np.empty(0), False, priority, 0)
    probe: dict[str, Any] = summarise_probe(ran or [empty])
    for name, run in halves.items():
        probe[name] = summarise_probe([run if isinstance(run, ProbeRun) else empty])
    probe["errors"] = [run for run in halves.values() if isinstance(run, str)]
    return probe
