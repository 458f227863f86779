"""The service benchmark's clients: moves, the baseline poll, the paced load, WebSocket readers.

:func:`run_segments` enables the machine and runs the conditions in alternating segments (see
:mod:`server.bench.service`), recording what the clients saw in one :class:`PhaseLog` per
condition and a pair of snapshots per segment.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import httpx
from websockets.asyncio.client import connect as ws_connect
from websockets.exceptions import WebSocketException

from server.bench.browser import ConsoleBrowser
from server.bench.http_probe import GetPool, ProbeError
from server.bench.launcher import ServiceBenchError
from server.bench.service_figures import Phase, PhaseLog, Snapshot

SEGMENT_S = 10.0
"""The two conditions alternate in segments of about this length [s] (see :func:`run_segments`)."""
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
REQUEST_TIMEOUT_S = 10.0
"""Timeout of any one HTTP request [s]."""


# ---- the processes ----------------------------------------------------------------------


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


def listening_pids(port: int, pids: list[int]) -> list[int]:
    """Those of ``pids`` holding the socket that listens on TCP ``port`` (``/proc/net/tcp``, ``tcp6``
    and each process's file descriptors); empty where none does or ``/proc`` does not say."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text(encoding="ascii").splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            # local_address is HEX_IP:HEX_PORT; state 0A is LISTEN; the inode is field 10 (proc(5)).
            if len(fields) > 9 and fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(f"socket:[{fields[9]}]")
    found = []
    for pid in pids:
        try:
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            continue  # gone meanwhile, or not ours to read
        links = set()
        for fd in fds:
            with contextlib.suppress(OSError):  # closed between the listing and the read
                links.add(os.readlink(fd))
        if links & inodes:
            found.append(pid)
    return found


# ---- the clients ------------------------------------------------------------------------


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
    client: httpx.AsyncClient, headers: dict[str, str], stop: asyncio.Event, logs: Callable[[], PhaseLog]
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


async def _sampler(client: httpx.AsyncClient, stop: asyncio.Event, log: PhaseLog) -> None:
    """Record /api/state's loop block once a second, with the time it was taken."""

    async def sample(_k: int) -> None:
        with contextlib.suppress(httpx.HTTPError, KeyError, ValueError):
            r = await client.get("/api/state")
            if r.status_code == 200:
                log.samples.append((time.perf_counter() - log.segment_start, dict(r.json()["loop"])))

    await _paced(1.0 / SAMPLE_EVERY_S, stop, sample)


async def _timed_get(pool: GetPool, path: str, log: PhaseLog) -> None:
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


async def _baseline_poll(pool: GetPool, stop: asyncio.Event, log: PhaseLog) -> None:
    """Poll /api/state at 20 Hz, one request at a time (the unloaded latency baseline)."""

    async def poll(_k: int) -> None:
        await _timed_get(pool, "/api/state", log)

    await _paced(BASELINE_POLL_HZ, stop, poll)


async def _load(
    pool: GetPool, rate_rps: float, stop: asyncio.Event, log: PhaseLog, in_flight: set[asyncio.Task[None]]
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


async def _ws_reader(url: str, rate_hz: float, index: int, log: PhaseLog, counting: asyncio.Event) -> None:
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
    client: httpx.AsyncClient, pool: GetPool, seconds: float, log: PhaseLog, snap: Callable[[], Awaitable[Snapshot]]
) -> Phase:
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
    log: PhaseLog,
    snap: Callable[[], Awaitable[Snapshot]],
    rate_rps: float,
    ws_clients: int,
    ws_rate_hz: float,
) -> Phase:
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


Snapshotter = Callable[[httpx.AsyncClient], Awaitable[Snapshot]]
"""Reads the loop's histograms and counters through a client, at a segment's boundary."""


async def run_segments(
    base: str,
    snapshot: Snapshotter,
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
    ``snapshot`` reads the loop's figures at each segment's start and end.
    """
    headers = {"Authorization": f"Bearer {token}"}
    limits = httpx.Limits(max_connections=8)  # moves, snapshots, samples: the load goes through ``pool``
    unloaded, loaded = PhaseLog(), PhaseLog()
    current = [unloaded]
    rounds = max(1, round(seconds / SEGMENT_S))
    segment_s = seconds / rounds
    host, port = base.removeprefix("http://").rsplit(":", 1)
    pool = GetPool(host, int(port), MAX_IN_FLIGHT)
    ws_url = base.replace("http://", "ws://", 1) + "/api/telemetry/ws"
    quiet: list[Phase] = []
    busy: list[Phase] = []
    segments: dict[str, list[Phase]] = {"unloaded": quiet, "loaded": busy, "console": [], "loaded+console": []}
    logs = {"unloaded": unloaded, "loaded": loaded, "console": PhaseLog(), "loaded+console": PhaseLog()}
    browser_rates: dict[str, list[dict[str, float]]] = {"console": [], "loaded+console": []}
    chromium = ConsoleBrowser() if browser else None
    if chromium is not None:
        await chromium.start()
    async with httpx.AsyncClient(base_url=base, timeout=REQUEST_TIMEOUT_S, limits=limits) as client:
        r = await client.post("/api/enable", headers=headers)
        if r.status_code != 200:
            raise ServiceBenchError(f"enable: {r.status_code} {r.text}")

        async def snap() -> Snapshot:
            return await snapshot(client)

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
