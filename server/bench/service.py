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

The controller's compute time comes the same way from ``arcsync_loop_compute_seconds`` (10 µs
buckets; the loop's work without the time inside the HAL, which on the sim HAL is the simulated
plant).  Because the histograms have bucket resolution only, ``/api/state`` is also sampled once
a second and the maximum of its ``loop.p99_jitter_us``, ``loop.p99_compute_us`` and
``loop.p99_hal_us`` (each a p99 over the last ≤ 5 s of ring rows) is reported per phase.

The load goes through :class:`server.bench.http_probe.GetPool`, a lean keep-alive client: httpx at
200 requests/s took most of a core here and so starved the server it was measuring.

Targets (the period is 1 ms): p99 |period − 1 ms| ≤ 50 µs (5 %), periods > 1.5 ms ≤ 0.1 %,
compute p99 ≤ 100 µs (10 %), ``GET /api/state`` p99 ≤ 10 ms.  Latencies are measured by the
client, from sending the request to having read the whole response, so they include the
client's own scheduling delay; on a shared machine that makes them an upper bound too.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import math
import os
import secrets
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import yaml
from prometheus_client.metrics_core import Metric
from prometheus_client.parser import text_string_to_metric_families
from websockets.asyncio.client import connect as ws_connect
from websockets.exceptions import WebSocketException

from arcsync_core.errors import ArcsyncError, ParameterError
from server.bench.browser import ConsoleBrowser
from server.bench.http_probe import GetPool, ProbeError
from server.config import load_config

TARGET_JITTER_US = 50.0
"""p99 of |period − sample period| may be at most this [µs] (5 % of 1 ms)."""
TARGET_LATE_SHARE = 0.001
"""At most this share of periods may exceed 1.5 sample periods (0.1 %)."""
TARGET_COMPUTE_US = 100.0
"""p99 of one cycle's compute time may be at most this [µs] (10 % of 1 ms)."""
TARGET_STATE_P99_MS = 10.0
"""p99 latency of ``GET /api/state`` may be at most this [ms]."""
TARGET_SCENE_HZ = 25.0
"""With the console open, the browser's scene must update at least this often [Hz]."""
TARGET_PLOT_HZ = 10.0
"""... and its plots redraw at least this often [Hz]."""
TARGET_ACHIEVED_SHARE = 0.95
"""The load actually served, and the telemetry each WebSocket client received, must reach at least
this share of what was offered (requests/s) or subscribed (messages/s): a server that keeps its
latency low by answering fewer requests, or a stream that thins out under load, has not met the
load it was given."""

LATE_FACTOR = 1.5
"""A period longer than this many sample periods is late (the loop's own definition)."""
SEGMENT_S = 10.0
"""The two conditions alternate in segments of about this length [s] (see :func:`_bench`)."""
STATE_WINDOW_S = 5.0
"""``/api/state``'s loop figures cover the last this many seconds of ring rows [s]."""
MOVE_EVERY_S = 1.5
"""A move is queued every this many seconds [s]; each takes 1 s, so the loop is nearly always moving."""
MOVE_TARGETS_MM = (30.0, 0.0)
"""The moves alternate between these targets [mm] on every axis (the machine starts at 0 mm)."""
MOVE_DURATION_S = 1.0
"""Duration of each cycloidal move [s]."""
BASELINE_POLL_HZ = 20.0
"""Rate of the unloaded phase's ``GET /api/state`` poll [Hz]."""
SAMPLE_EVERY_S = 1.0
"""``/api/state``'s loop figures are sampled this often [s]."""
LOAD_PATHS = ("/api/state", "/api/telemetry?seconds=1", "/api/moves", "/api/runs", "/api/events", "/metrics")
"""The load client's requests, issued round-robin."""
WS_FIELDS = ("measured_mm", "tracking_error_mm")
"""The telemetry fields the WebSocket clients subscribe to."""
MAX_IN_FLIGHT = 64
"""The load client never has more requests than this open; a request due beyond it is dropped (counted)."""
STARTUP_TIMEOUT_S = 60.0
"""How long the server may take to answer ``/healthz`` [s] (the loop process builds its machine first)."""
REQUEST_TIMEOUT_S = 10.0
"""Timeout of any one HTTP request [s]."""
STOP_TIMEOUT_S = 15.0
"""How long the server may take to shut down after SIGTERM before it is killed [s]."""


class ServiceBenchError(ArcsyncError):
    """The server under test did not start or did not answer as a benchmark needs."""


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


def parse_counter(metrics_text: str, name: str) -> int:
    """The value of one unlabelled counter in Prometheus text (``name`` with its ``_total``)."""
    for family in _metric_families(metrics_text).values():
        for sample in family.samples:
            if sample.name == name and not sample.labels:
                return int(sample.value)
    raise ServiceBenchError(f"metrics: no {name} in /metrics")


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


def _percentile_ms(latencies_s: list[float], q: float) -> float:
    """The q-th percentile of latencies given in seconds, in ms (``nan`` if there are none)."""
    return float(np.percentile(latencies_s, q)) * 1e3 if latencies_s else math.nan


# ---- the server -------------------------------------------------------------------------


def _free_port() -> int:
    # Bound and released at once: another process could take it meanwhile, but on a benchmark
    # machine that race is far less likely than a clash on a fixed port.
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _log_tail(path: Path, n_chars: int = 2000) -> str:
    try:
        return path.read_text(encoding="utf-8", errors="replace")[-n_chars:]
    except OSError:
        return "(no log)"


def _start_server(config: Path, workdir: Path, token: str) -> tuple[subprocess.Popen[bytes], str, Path]:
    """Start ``arcsync serve`` on a copy of ``config`` in ``workdir``; (process, base URL, log file)."""
    copy = workdir / config.name
    # The copy's database lives in ``workdir``: a relative data_dir (the reference's ../data)
    # would otherwise land beside the temporary folder, shared by every run.
    data = yaml.safe_load(config.read_text(encoding="utf-8"))
    data.setdefault("server", {})["data_dir"] = "data"
    copy.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True), encoding="utf-8")
    port = _free_port()
    log_path = workdir / "server.log"
    env = dict(os.environ, ARCSYNC_TOKEN=token)
    root = Path(__file__).resolve().parents[2]
    with log_path.open("wb") as log:
        # The log file, not a pipe: nobody reads the server's output while it runs, and a full
        # pipe would block uvicorn's logging and so its request handling.
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "server.cli",
                "serve",
                "--config",
                str(copy),
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
            ],
            cwd=root,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    return proc, f"http://127.0.0.1:{port}", log_path


def _wait_healthy(proc: subprocess.Popen[bytes], base: str, log_path: Path) -> None:
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    with httpx.Client(base_url=base, timeout=2.0) as client:
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise ServiceBenchError(f"server: exited with {proc.returncode} at start-up:\n{_log_tail(log_path)}")
            with contextlib.suppress(httpx.HTTPError):
                if client.get("/healthz").json().get("ok"):
                    return
            time.sleep(0.2)
    raise ServiceBenchError(f"server: no healthy /healthz within {STARTUP_TIMEOUT_S:g} s:\n{_log_tail(log_path)}")


def _stop_server(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is not None:
        return
    proc.terminate()  # uvicorn shuts down gracefully on SIGTERM: the lifespan disables and stops the loop
    try:
        proc.wait(STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5.0)


# ---- the clients ------------------------------------------------------------------------


@dataclass
class _Snapshot:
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


@dataclass
class _PhaseLog:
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


def process_cpu_s(pid: int) -> float:
    """CPU time [s] (user + system) a process has used so far, from ``/proc``; ``nan`` where there is none."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text(encoding="ascii").rsplit(")", 1)[1].split()
        # After the command name: state is field 3, utime and stime are fields 14 and 15 (proc(5)).
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


def child_pids(pid: int) -> list[int]:
    """The processes whose parent is ``pid``, from ``/proc`` (empty where there is none)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text(encoding="ascii").rsplit(")", 1)[1].split()
        except (OSError, IndexError, UnicodeDecodeError):
            continue  # gone meanwhile, or not readable
        if len(fields) > 1 and fields[1] == str(pid):
            out.append(int(stat.parent.name))
    return out


def _host_load() -> list[float]:
    """The 1, 5 and 15 min load averages (runnable processes), or nan where there are none."""
    try:
        return list(os.getloadavg())
    except OSError:
        return [math.nan] * 3


_Phase = tuple[_Snapshot, _Snapshot]
"""A phase's snapshots at its start and its end."""


async def _snapshot(client: httpx.AsyncClient, server_pid: int, loop_pids: list[int]) -> _Snapshot:
    metrics, state = await asyncio.gather(client.get("/metrics"), client.get("/api/state"))
    metrics.raise_for_status()
    state.raise_for_status()
    edges, cumulative = parse_histogram(metrics.text)
    compute_edges, compute_cumulative = parse_histogram(metrics.text, "arcsync_loop_compute_seconds")
    busy_edges, busy_cumulative = parse_histogram(metrics.text, "arcsync_loop_busy_seconds")
    loop_cpu_s = sum(process_cpu_s(p) for p in loop_pids) if loop_pids else math.nan
    return _Snapshot(
        time.perf_counter(),
        time.process_time(),
        process_cpu_s(server_pid),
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
    )


async def _paced(rate_hz: float, stop: asyncio.Event, action: Callable[[int], Awaitable[None]]) -> None:
    """Call ``action(k)`` at ``rate_hz`` on an absolute schedule until ``stop`` is set.

    The schedule does not slip when an action is slow: the next one starts at its own time (or at
    once, if that is past), so the rate holds as long as the actions keep up.
    """
    t0 = time.perf_counter()
    k = 0
    while not stop.is_set():
        delay = t0 + k / rate_hz - time.perf_counter()
        if delay > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), delay)
            if stop.is_set():
                return
        await action(k)
        k += 1


async def _mover(
    client: httpx.AsyncClient, headers: dict[str, str], stop: asyncio.Event, logs: Callable[[], _PhaseLog]
) -> None:
    """Queue a move every 1.5 s, alternating 30 mm and 0 mm, into whichever phase is current."""

    async def queue(k: int) -> None:
        target = MOVE_TARGETS_MM[k % len(MOVE_TARGETS_MM)]
        body = {"targets_mm": [target] * 3, "profile": "cycloidal", "duration_s": MOVE_DURATION_S}
        try:
            r = await client.post("/api/moves", json=body, headers=headers)
        except httpx.HTTPError:
            logs().moves_refused += 1
            return
        if r.status_code == 202:
            logs().moves_queued += 1
        else:
            logs().moves_refused += 1

    await _paced(1.0 / MOVE_EVERY_S, stop, queue)


async def _sampler(client: httpx.AsyncClient, stop: asyncio.Event, log: _PhaseLog) -> None:
    """Record /api/state's loop block once a second, with the time it was taken."""

    async def sample(_k: int) -> None:
        with contextlib.suppress(httpx.HTTPError, KeyError, ValueError):
            r = await client.get("/api/state")
            if r.status_code == 200:
                log.samples.append((time.perf_counter() - log.segment_start, dict(r.json()["loop"])))

    await _paced(1.0 / SAMPLE_EVERY_S, stop, sample)


async def _timed_get(pool: GetPool, path: str, log: _PhaseLog) -> None:
    """One GET, counted and (when it succeeds) timed per path: send to whole response read [s]."""
    t0 = time.perf_counter()
    try:
        status, _body = await asyncio.wait_for(pool.get(path), REQUEST_TIMEOUT_S)
    except (OSError, ProbeError, TimeoutError) as exc:
        log.failed += 1
        why = f"{path} {type(exc).__name__}"
        log.failures[why] = log.failures.get(why, 0) + 1
        return
    elapsed = time.perf_counter() - t0
    if status != 200:
        log.failed += 1
        why = f"{path} HTTP {status}"
        log.failures[why] = log.failures.get(why, 0) + 1
        return
    log.requests[path] = log.requests.get(path, 0) + 1
    log.latencies_s.setdefault(path, []).append(elapsed)


async def _baseline_poll(pool: GetPool, stop: asyncio.Event, log: _PhaseLog) -> None:
    """Poll /api/state at 20 Hz, one request at a time (the unloaded latency baseline)."""

    async def poll(_k: int) -> None:
        await _timed_get(pool, "/api/state", log)

    await _paced(BASELINE_POLL_HZ, stop, poll)


async def _load(
    pool: GetPool, rate_rps: float, stop: asyncio.Event, log: _PhaseLog, in_flight: set[asyncio.Task[None]]
) -> None:
    """Launch ``rate_rps`` GETs per second round-robin over LOAD_PATHS without waiting for them.

    Open loop on purpose: a slow server does not slow the offered load (as it would if each
    request waited for the last), up to MAX_IN_FLIGHT open requests; beyond that a request is
    dropped and counted, so the achieved rate shows the shortfall.
    """

    async def launch(k: int) -> None:
        if len(in_flight) >= MAX_IN_FLIGHT:
            log.dropped += 1
            return
        task = asyncio.create_task(_timed_get(pool, LOAD_PATHS[k % len(LOAD_PATHS)], log))
        in_flight.add(task)
        task.add_done_callback(in_flight.discard)

    await _paced(rate_rps, stop, launch)


async def _ws_reader(url: str, rate_hz: float, index: int, log: _PhaseLog, counting: asyncio.Event) -> None:
    """Subscribe to the telemetry WebSocket at ``rate_hz`` and read every message until cancelled.

    Only samples (messages with a ``tick``) received while ``counting`` is set are counted, so
    the connection and subscription handshake fall outside the measured phase.
    """
    try:
        async with ws_connect(url, max_size=1 << 20, open_timeout=REQUEST_TIMEOUT_S) as ws:
            await ws.send(json.dumps({"rate_hz": rate_hz, "fields": list(WS_FIELDS)}))
            async for message in ws:
                if counting.is_set() and "tick" in json.loads(message):
                    log.ws_messages[index] += 1
    except (OSError, WebSocketException, TimeoutError, ValueError):
        log.ws_errors += 1


async def _drain(tasks: set[asyncio.Task[None]], timeout_s: float) -> None:
    """Let the open requests finish (they were launched in the phase), cancelling any that do not in time."""
    if tasks:
        _done, pending = await asyncio.wait(set(tasks), timeout=timeout_s)
        for task in pending:
            task.cancel()
        await asyncio.gather(*pending, return_exceptions=True)


async def _cancel(*tasks: asyncio.Task[None]) -> None:
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


async def _unloaded_segment(
    client: httpx.AsyncClient, pool: GetPool, seconds: float, log: _PhaseLog, snap: Callable[[], Awaitable[_Snapshot]]
) -> _Phase:
    """One unloaded segment: the 20 Hz baseline poll and the 1 Hz sampler; its boundary snapshots."""
    start = await snap()
    log.segment_start = time.perf_counter()
    stop = asyncio.Event()
    tasks = [asyncio.create_task(_baseline_poll(pool, stop, log)), asyncio.create_task(_sampler(client, stop, log))]
    await asyncio.sleep(seconds)
    stop.set()
    end = await snap()
    await asyncio.gather(*tasks)
    return start, end


async def _loaded_segment(
    client: httpx.AsyncClient,
    pool: GetPool,
    ws_url: str,
    seconds: float,
    log: _PhaseLog,
    snap: Callable[[], Awaitable[_Snapshot]],
    rate_rps: float,
    ws_clients: int,
    ws_rate_hz: float,
) -> _Phase:
    """One loaded segment: sampler, paced load and the WebSocket clients; its boundary snapshots."""
    stop = asyncio.Event()
    counting = asyncio.Event()
    in_flight: set[asyncio.Task[None]] = set()
    if not log.ws_messages:
        log.ws_messages = [0] * ws_clients
    readers = [asyncio.create_task(_ws_reader(ws_url, ws_rate_hz, i, log, counting)) for i in range(ws_clients)]
    # A short pause so that the WebSocket connections, opened just above, are up (and
    # subscribed) when the segment starts, rather than handshaking inside it.
    await asyncio.sleep(0.2)
    start = await snap()
    log.segment_start = time.perf_counter()
    counting.set()
    tasks = [
        asyncio.create_task(_sampler(client, stop, log)),
        asyncio.create_task(_load(pool, rate_rps, stop, log, in_flight)),
    ]
    await asyncio.sleep(seconds)
    stop.set()
    counting.clear()
    end = await snap()
    await asyncio.gather(*tasks)
    await _drain(in_flight, REQUEST_TIMEOUT_S)
    await _cancel(*readers)
    return start, end


async def _bench(
    base: str,
    server_pid: int,
    loop_pids: list[int],
    token: str,
    seconds: float,
    rate_rps: float,
    ws_clients: int,
    ws_rate_hz: float,
    browser: bool = False,
) -> dict[str, Any]:
    """Enable the machine, run both conditions in alternating segments; each one's segments, then the logs.

    The machine is shared with other work that comes and goes: run back to back, a noisy
    minute can fall wholly on one condition.  Alternating segments of SEGMENT_S spread it over both.
    """
    headers = {"Authorization": f"Bearer {token}"}
    limits = httpx.Limits(max_connections=8)  # moves, snapshots, samples: the load goes through ``pool``
    unloaded, loaded = _PhaseLog(), _PhaseLog()
    current = [unloaded]
    rounds = max(1, round(seconds / SEGMENT_S))
    segment_s = seconds / rounds
    host, port = base.removeprefix("http://").rsplit(":", 1)
    pool = GetPool(host, int(port), MAX_IN_FLIGHT)
    ws_url = base.replace("http://", "ws://", 1) + "/api/telemetry/ws"
    quiet: list[_Phase] = []
    busy: list[_Phase] = []
    segments: dict[str, list[_Phase]] = {"unloaded": quiet, "loaded": busy, "console": [], "loaded+console": []}
    logs = {"unloaded": unloaded, "loaded": loaded, "console": _PhaseLog(), "loaded+console": _PhaseLog()}
    browser_rates: dict[str, list[dict[str, float]]] = {"console": [], "loaded+console": []}
    chromium = ConsoleBrowser() if browser else None
    if chromium is not None:
        await chromium.start()
    async with httpx.AsyncClient(base_url=base, timeout=REQUEST_TIMEOUT_S, limits=limits) as client:
        r = await client.post("/api/enable", headers=headers)
        if r.status_code != 200:
            raise ServiceBenchError(f"enable: {r.status_code} {r.text}")

        async def snap() -> _Snapshot:
            return await _snapshot(client, server_pid, loop_pids)

        move_stop = asyncio.Event()
        mover = asyncio.create_task(_mover(client, headers, move_stop, lambda: current[0]))
        try:
            for _ in range(rounds):
                current[0] = unloaded
                quiet.append(await _unloaded_segment(client, pool, segment_s, unloaded, snap))
                current[0] = loaded
                busy.append(
                    await _loaded_segment(
                        client, pool, ws_url, segment_s, loaded, snap, rate_rps, ws_clients, ws_rate_hz
                    )
                )
                if chromium is not None:
                    # The console open in Chromium, first with the unloaded poll (one operator
                    # watching), then with the full load: a fresh page each segment, opened before
                    # the segment starts and closed after it, so the other conditions run without
                    # a browser rendering alongside.
                    for name, loaded_too in (("console", False), ("loaded+console", True)):
                        current[0] = logs[name]
                        await chromium.open(base, token)
                        measuring = asyncio.create_task(chromium.measure(max(1.0, segment_s - 1.0)))
                        if loaded_too:
                            pair = await _loaded_segment(
                                client, pool, ws_url, segment_s, logs[name], snap, rate_rps, ws_clients, ws_rate_hz
                            )
                        else:
                            pair = await _unloaded_segment(client, pool, segment_s, logs[name], snap)
                        segments[name].append(pair)
                        browser_rates[name].append(await measuring)
                        await chromium.close_page()
        finally:
            move_stop.set()
            await _cancel(mover)
            with contextlib.suppress(httpx.HTTPError):
                await client.post("/api/disable", headers=headers)
            await pool.close()
            if chromium is not None:
                await chromium.stop()
    return {"segments": segments, "logs": logs, "browser_rates": browser_rates}


# ---- the figures ------------------------------------------------------------------------


def _delta_quantile(edges_s: list[float], before: list[int], after: list[int], q: float) -> float:
    """The q-quantile bound [s] of what a cumulative histogram gained between two reads."""
    gained = np.diff(np.asarray(after, dtype=np.int64) - np.asarray(before, dtype=np.int64), prepend=0)
    return histogram_quantile_bound(edges_s, [int(n) for n in gained], q)


def _sum_segments(segments: list[_Phase]) -> tuple[_Snapshot, _Snapshot]:
    """One (start, end) pair whose differences are the sums over the segments' differences."""
    first = segments[0][0]
    for a, b in segments:
        if (a.edges_s, a.compute_edges_s, a.busy_edges_s) != (
            b.edges_s,
            b.compute_edges_s,
            b.busy_edges_s,
        ) or a.edges_s != first.edges_s:
            raise ServiceBenchError("metrics: a histogram's buckets changed during the run")

    def total(get: Callable[[_Snapshot], Any]) -> Any:
        return sum(
            (np.asarray(get(b), dtype=np.float64) - np.asarray(get(a), dtype=np.float64) for a, b in segments),
            np.float64(0.0),
        )

    zero = _Snapshot(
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
    )
    summed = _Snapshot(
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
    )
    return zero, summed


def _phase_figures(
    segments: list[_Phase], log: _PhaseLog, period_s: float, *, rate_rps: float | None, ws_rate_hz: float | None
) -> dict[str, Any]:
    """The figures of one condition, summed over its segments' snapshots, and what the clients saw."""
    a, b = _sum_segments(segments)
    cumulative = np.asarray(b.cumulative, dtype=np.int64) - np.asarray(a.cumulative, dtype=np.int64)
    per_bucket = [int(n) for n in np.diff(cumulative, prepend=0)]
    hist = histogram_figures(a.edges_s, per_bucket, period_s)
    compute_p99_bound_s = _delta_quantile(a.compute_edges_s, a.compute_cumulative, b.compute_cumulative, 0.99)
    busy_p99_bound_s = _delta_quantile(a.busy_edges_s, a.busy_cumulative, b.busy_cumulative, 0.99)
    duration_s = b.t - a.t
    # Samples whose 5 s window lies wholly inside their segment, when segments are long enough
    # to have any; otherwise every sample (its window then reaches back into what came before).
    clean = [loop for offset, loop in log.samples if offset >= STATE_WINDOW_S]
    used = clean or [loop for _, loop in log.samples]
    completed = sum(log.requests.values())
    state = log.latencies_s.get("/api/state", [])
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
        "sampled_p99_hal_us_max": max((float(s.get("p99_hal_us", math.nan)) for s in used), default=math.nan),
        "sampled_p99_compute_us_max": max((float(s["p99_compute_us"]) for s in used), default=math.nan),
        "state_samples": len(used),
        "state_samples_window_inside_phase": bool(clean),
        "state_requests": len(state),
        "state_p50_ms": _percentile_ms(state, 50.0),
        "state_p99_ms": _percentile_ms(state, 99.0),
        "state_max_ms": max(state) * 1e3 if state else math.nan,
        "latency_ms": {
            path: {"n": len(lat), "p50": _percentile_ms(lat, 50.0), "p99": _percentile_ms(lat, 99.0)}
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
        # process (uvicorn and its threads) and its loop process (which spins out each period's end).
        "client_cpu_share": (b.client_cpu_s - a.client_cpu_s) / duration_s,
        "server_api_cpu_share": (b.server_cpu_s - a.server_cpu_s) / duration_s,
        "loop_cpu_share": (b.loop_cpu_s - a.loop_cpu_s) / duration_s,
    }


def missing_figures(phase: dict[str, Any]) -> list[str]:
    """The figures a verdict needs that one phase does not have: ``nan`` (nothing was measured) or a
    count of zero where something must have been counted.  ``inf`` is a measurement (a value in the
    histogram's open last bucket), not a gap."""
    must_count = ("duration_s", "cycles", "histogram_periods", "state_requests", "state_samples")
    must_measure = (
        "p99_abs_period_dev_us_bound",
        "sampled_p99_jitter_us_max",
        "share_over_1_5ms",
        "p99_compute_us_bound",
        "state_p99_ms",
        "achieved_rps",
    )
    browser = ("browser_scene_hz_min", "browser_plot_redraw_hz_min")
    missing = [key for key in must_count if not phase.get(key, 0) > 0]
    missing += [
        key
        for key in (*must_measure, *(k for k in browser if k in phase))
        if not isinstance(phase.get(key), int | float) or math.isnan(phase[key])
    ]
    if phase.get("ws_target_hz") is not None and phase.get("ws_clients", 0) > 0:
        rates = phase.get("ws_messages_per_s_per_client", [])
        if len(rates) != phase["ws_clients"] or any(math.isnan(r) for r in rates):
            missing.append("ws_messages_per_s_per_client")
    return missing


def phase_verdicts(phase: dict[str, Any]) -> dict[str, bool]:
    """Whether each target was met in one phase (a ``nan`` figure fails, as nothing was shown).

    Besides the timing targets, the phase must have carried the load it was offered: no request
    failed or was dropped, at least :data:`TARGET_ACHIEVED_SHARE` of the offered request rate was
    served, every move queued was accepted, and (where WebSocket clients ran) each of them received
    at least that share of its subscribed rate without an error; and every figure a verdict needs
    was measured (``data_complete``, see :func:`missing_figures`).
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
    return {
        **browser,
        "p99_abs_period_dev_us_bound": phase["p99_abs_period_dev_us_bound"] <= TARGET_JITTER_US,
        "sampled_p99_jitter_us_max": phase["sampled_p99_jitter_us_max"] <= TARGET_JITTER_US,
        "share_over_1_5ms": phase["share_over_1_5ms"] <= TARGET_LATE_SHARE,
        "p99_compute_us_bound": phase["p99_compute_us_bound"] <= TARGET_COMPUTE_US,
        "state_p99_ms": phase["state_p99_ms"] <= TARGET_STATE_P99_MS,
        "requests_failed": phase["requests_failed"] == 0,
        "requests_dropped": phase["requests_dropped"] == 0,
        "achieved_rps": phase["achieved_rps"] >= TARGET_ACHIEVED_SHARE * phase["target_rps"],
        **ws,
        "moves_refused": phase["moves_queued"] > 0 and phase["moves_refused"] == 0,
        "data_complete": not missing_figures(phase),
    }


def run_service_bench(
    config: Path,
    *,
    seconds: float = 60.0,
    rate_rps: float = 200.0,
    ws_clients: int = 2,
    ws_rate_hz: float = 50.0,
    browser: bool = False,
) -> dict[str, Any]:
    """Start the server on ``config``, run the unloaded and the loaded phase, stop it; the figures.

    With ``browser``, a third condition runs in the same rotation: the loaded one with the
    console open in Chromium, with the rates the browser sees (:mod:`server.bench.browser`).

    ``seconds`` is each phase's length [s], ``rate_rps`` the load client's offered rate
    [requests/s], ``ws_clients`` the WebSocket clients and ``ws_rate_hz`` their subscribed rate
    [Hz].  Returns ``{"config", "seconds", "rate_rps", "ws_clients", "ws_rate_hz",
    "sample_period_us", "realtime", "targets", "phases": {"unloaded": ..., "loaded": ...},
    "verdicts": {...}, "passed"}`` (:func:`phase_verdicts` per phase; ``passed`` if all hold) with
    the per-phase figures of :func:`_phase_figures` (units in the key names: ``_us``, ``_ms``,
    ``_s``, ``_hz``, ``_rps``).  The server is always stopped, and its temporary directory
    removed, whatever happens.
    """
    for name, value in (("seconds", seconds), ("rate_rps", rate_rps), ("ws_rate_hz", ws_rate_hz)):
        if not (math.isfinite(value) and value > 0):
            raise ParameterError(f"{name}: {value} must be a finite number > 0")
    if not 1.0 <= ws_rate_hz <= 100.0:
        raise ParameterError(f"ws_rate_hz: {ws_rate_hz} must be in [1, 100] (the server's subscription bound)")
    if ws_clients < 0:
        raise ParameterError(f"ws_clients: {ws_clients} must be >= 0")
    config = Path(config).resolve()
    period_s = load_config(config).sample_period_s  # also refuses a bad config before anything starts
    token = secrets.token_urlsafe(24)
    with tempfile.TemporaryDirectory(prefix="arcsync-bench-") as tmp:
        proc, base, log_path = _start_server(config, Path(tmp), token)
        try:
            _wait_healthy(proc, base, log_path)
            # The loop process is the API process's only child (spawned by the lifespan); its CPU
            # use shows how much of the machine the real-time spin leaves to everything else.
            loop_pids = child_pids(proc.pid)
            load_start = _host_load()
            try:
                run = asyncio.run(
                    _bench(base, proc.pid, loop_pids, token, seconds, rate_rps, ws_clients, ws_rate_hz, browser)
                )
            except (httpx.HTTPError, KeyError, ValueError) as exc:
                raise ServiceBenchError(f"server: {exc!r}\n{_log_tail(log_path)}") from exc
            load_end = _host_load()
        finally:
            _stop_server(proc)
    segments, logs = run["segments"], run["logs"]
    phases: dict[str, dict[str, Any]] = {
        "unloaded": _phase_figures(
            segments["unloaded"], logs["unloaded"], period_s, rate_rps=BASELINE_POLL_HZ, ws_rate_hz=None
        ),
        "loaded": _phase_figures(
            segments["loaded"], logs["loaded"], period_s, rate_rps=rate_rps, ws_rate_hz=ws_rate_hz
        ),
    }
    if browser:
        for name, loaded_too in (("console", False), ("loaded+console", True)):
            figures = _phase_figures(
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
            "state_p99_ms": TARGET_STATE_P99_MS,
            "browser_scene_hz": TARGET_SCENE_HZ,
            "browser_plot_hz": TARGET_PLOT_HZ,
            "achieved_share_of_offered": TARGET_ACHIEVED_SHARE,
        },
        "phases": phases,
        "verdicts": verdicts,
        # The one answer: every target of every condition met, with the load that was offered.
        "passed": all(all(v.values()) for v in verdicts.values()),
    }


# ---- the table --------------------------------------------------------------------------


def _fmt(value: float, spec: str, unit: str = "") -> str:
    """``value`` formatted with its unit; ``-`` for nan (nothing measured), ``unbounded`` for inf."""
    if math.isnan(value):
        return "-"
    if math.isinf(value):
        return "unbounded"
    return f"{value:{spec}}{unit}"


def format_service_bench(result: dict[str, Any]) -> str:
    """A plain-text table: one row per figure, the conditions side by side, targets marked pass/FAIL."""
    names = list(result["phases"])
    phases = [result["phases"][n] for n in names]
    verdicts = [result["verdicts"][n] for n in names]

    share_pct = 100 * TARGET_ACHIEVED_SHARE

    def ws_rate(phase: dict[str, Any]) -> str:
        rates = phase["ws_messages_per_s_per_client"]
        return "-" if not rates else "/".join(f"{r:.1f}" for r in rates) + " Hz"

    def bound(key: str, spec: str, unit: str) -> Callable[[dict[str, Any]], str]:
        return lambda ph: "≤ " + _fmt(ph[key], spec, unit)

    def plain(key: str, spec: str, unit: str = "") -> Callable[[dict[str, Any]], str]:
        return lambda ph: _fmt(ph[key], spec, unit) if key in ph else "-"

    def pct(ph: dict[str, Any]) -> str:
        return f"{_fmt(100 * ph['share_over_1_5ms'], '.3f', ' %')} ({ph['periods_over_1_5ms']})"

    def share(key: str) -> Callable[[dict[str, Any]], str]:
        return lambda ph: _fmt(100 * ph[key], ".0f", " %")

    # (label, verdict key or "", cell of one phase, target)
    specs: list[tuple[str, str, Callable[[dict[str, Any]], str], str]] = [
        ("loop periods (histogram)", "", lambda ph: f"{ph['histogram_periods']}", ""),
        ("loop rate", "", plain("loop_rate_hz", ".1f", " Hz"), ""),
        (
            "p99 |period - 1 ms|, histogram bound",
            "p99_abs_period_dev_us_bound",
            bound("p99_abs_period_dev_us_bound", ".0f", " µs"),
            f"≤ {TARGET_JITTER_US:g} µs (5 %)",
        ),
        (
            "p99 |period - 1 ms|, max of 1 s samples",
            "sampled_p99_jitter_us_max",
            plain("sampled_p99_jitter_us_max", ".1f", " µs"),
            f"≤ {TARGET_JITTER_US:g} µs (5 %)",
        ),
        ("periods > 1.5 ms", "share_over_1_5ms", pct, f"≤ {100 * TARGET_LATE_SHARE:g} %"),
        ("late periods (counter delta)", "", lambda ph: f"{ph['late_periods']}", ""),
        ("overruns (> 2 periods behind)", "", lambda ph: f"{ph['overruns']}", ""),
        (
            "controller compute p99, histogram bound",
            "p99_compute_us_bound",
            bound("p99_compute_us_bound", ".0f", " µs"),
            f"≤ {TARGET_COMPUTE_US:g} µs (10 %)",
        ),
        ("controller compute p99, max of 1 s samples", "", plain("sampled_p99_compute_us_max", ".1f", " µs"), ""),
        ("loop busy p99 without the HAL, histogram bound", "", bound("p99_busy_us_bound", ".0f", " µs"), ""),
        ("sim plant (inside the HAL) p99, max of 1 s samples", "", plain("sampled_p99_hal_us_max", ".1f", " µs"), ""),
        ("GET /api/state p50", "", plain("state_p50_ms", ".2f", " ms"), ""),
        ("GET /api/state p99", "state_p99_ms", plain("state_p99_ms", ".2f", " ms"), f"≤ {TARGET_STATE_P99_MS:g} ms"),
        ("GET /api/state timed", "", lambda ph: f"{ph['state_requests']}", ""),
        (
            "requests/s achieved (offered)",
            "achieved_rps",
            lambda ph: f"{_fmt(ph['achieved_rps'], '.1f')} ({ph['target_rps']:g})",
            f"≥ {share_pct:g} % of offered",
        ),
        ("requests failed", "requests_failed", lambda ph: f"{ph['requests_failed']}", "0"),
        (
            f"requests dropped (over {MAX_IN_FLIGHT} in flight)",
            "requests_dropped",
            lambda ph: f"{ph['requests_dropped']}",
            "0",
        ),
        (
            f"WS samples/s per client (subscribed {result['ws_rate_hz']:g} Hz)",
            "ws_messages_per_s_per_client",
            ws_rate,
            f"≥ {share_pct:g} % of subscribed",
        ),
        (
            "WS samples received (errors)",
            "ws_errors",
            lambda ph: f"{ph['ws_messages']} ({ph['ws_errors']})",
            "no errors",
        ),
        (
            "moves queued / refused",
            "moves_refused",
            lambda ph: f"{ph['moves_queued']} / {ph['moves_refused']}",
            "none refused",
        ),
        ("figures missing", "data_complete", lambda ph: ", ".join(missing_figures(ph)) or "none", "none"),
        ("CPU, server API process (of one core)", "", share("server_api_cpu_share"), ""),
        ("CPU, loop process (of one core)", "", share("loop_cpu_share"), ""),
        ("CPU, bench client (of one core)", "", share("client_cpu_share"), ""),
    ]
    if any("browser_scene_hz_min" in ph for ph in phases):
        specs += [
            ("browser: viser messages/s arriving (min)", "", plain("browser_viser_messages_hz_min", ".1f", " Hz"), ""),
            ("browser: animation frames/s (min)", "", plain("browser_render_fps_min", ".1f", " Hz"), ""),
            (
                "browser: scene updates/s (min of the two)",
                "browser_scene_hz_min",
                plain("browser_scene_hz_min", ".1f", " Hz"),
                f"≥ {TARGET_SCENE_HZ:g} Hz",
            ),
            (
                "browser: plot redraws/s (min)",
                "browser_plot_redraw_hz_min",
                plain("browser_plot_redraw_hz_min", ".1f", " Hz"),
                f"≥ {TARGET_PLOT_HZ:g} Hz",
            ),
        ]

    def cell(v: dict[str, bool], key: str, text: str) -> str:
        return f"{text} {'pass' if v[key] else 'FAIL'}" if key in v and text else text

    rows = [
        (label, *(cell(v, key, fn(ph)) for ph, v in zip(phases, verdicts, strict=True)), target)
        for label, key, fn, target in specs
    ]
    header = ("figure", *names, "target")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: tuple[str, ...]) -> str:
        return "  ".join(
            c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    rule = "-" * (sum(widths) + 2 * (len(widths) - 1))
    first = phases[0]
    head = (
        f"service bench: {result['seconds']:g} s per condition in {first['segments']} alternating segments "
        f"each, {result['sample_period_us']:g} µs period, "
        f"loop real-time priority: {'yes' if result['realtime'] else 'NO (normal scheduling)'}; "
        f"{result['host']['cpus']} CPUs, load average {result['host']['loadavg_start'][0]:.2f} at start, "
        f"{result['host']['loadavg_end'][0]:.2f} at end"
    )
    out = [head, line(header), rule, *(line(r) for r in rows), rule]
    # Every failed verdict is named, by its row's label (or its key, should one have no row).
    labels = {key: label for label, key, _fn, _t in specs if key}
    failed = [
        f"{labels.get(key, key)} ({name})"
        for name, v in zip(names, verdicts, strict=True)
        for key, ok in v.items()
        if not ok
    ]
    out.append("all targets met" if not failed else "FAILED: " + ", ".join(failed))
    for name, phase in zip(names, phases, strict=True):
        if phase["failures"]:
            causes = ", ".join(f"{k} ×{n}" for k, n in sorted(phase["failures"].items()))
            out.append(f"failed requests ({name}): {causes}")
    out.append("loaded latency per endpoint, p50 / p99 [ms]:")
    out += [
        f"  {path:<26} {_fmt(lat['p50'], '.1f')} / {_fmt(lat['p99'], '.1f')}  (n={lat['n']})"
        for path, lat in result["phases"]["loaded"]["latency_ms"].items()
    ]
    return "\n".join(out)
