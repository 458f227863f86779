"""``arcsync bench console``: how soon a watcher's freshly loaded console shows live plots.

The server is started on a copy of the config (console on, sim HAL as configured); Chromium
(Debian's ``/usr/bin/chromium``, Playwright) then loads the landing page without the token
``loads`` times, each in a fresh browser context, as a watcher opening the console does.  A
script added before each page loads (:data:`server.bench.browser.PLOTS_LIVE_INIT_JS`) times, on
the console frame's own clock, its load event and the first moment all four charts show live
data.  The figure per load is the gap [ms]; the verdict asks every load to get there within
:data:`TARGET_LIVE_MS`.  A load that never shows live plots within :data:`LOAD_TIMEOUT_S` is None
and fails the verdict, as does any "publishing a frame failed" in the server's log.

Beside it, the host: a bare-loop probe (:func:`server.bench.latency.probe_host`) just before the
server starts, and the hypervisor's steal while the loads ran; software WebGL takes a core of
this 2-core VM, so a slow minute of the host shows in both.
"""

from __future__ import annotations

import asyncio
import secrets
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from server.bench.browser import CHROMIUM, CHROMIUM_ARGS, PLOTS_LIVE_INIT_JS, VIEWPORT, plots_live
from server.bench.latency import host_steal_s, probe_host, steal_share
from server.bench.launcher import copy_config, start_server, stop_server, wait_healthy, wait_start_probe
from server.bench.service import FRAME_FAILURE

TARGET_LIVE_MS = 2000.0
"""Every load must show live plots within this long of its frame's load event [ms]."""
LOAD_TIMEOUT_S = 20.0
"""A load with no live plots this long after the page was asked for has failed [s]."""
PROBE_S = 5.0
"""The bare-loop probe before the server starts [s]."""
MIN_LOADS, MAX_LOADS = 1, 200


async def _load_times(url: str, loads: int) -> list[float | None]:
    from playwright.async_api import async_playwright  # dev dependency: only the benchmarks need it

    times: list[float | None] = []
    async with async_playwright() as pw:
        browser = await pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            for _ in range(loads):
                context = await browser.new_context(viewport=VIEWPORT)  # type: ignore[arg-type]
                await context.add_init_script(PLOTS_LIVE_INIT_JS)
                page = await context.new_page()
                await page.goto(url + "/")
                live: float | None = None
                deadline = time.monotonic() + LOAD_TIMEOUT_S
                while live is None and time.monotonic() < deadline:
                    await asyncio.sleep(0.1)
                    for frame in page.frames:
                        if "/viser" in frame.url:
                            try:
                                live = plots_live(await frame.evaluate("window.arcsyncPlots || null"))
                            except Exception:  # still navigating: its window is not there yet
                                live = None
                times.append(live)
                await context.close()
        finally:
            await browser.close()
    return times


def run_console_bench(config: Path, loads: int = 20) -> dict[str, Any]:
    """``loads`` watcher page loads against a server on ``config``; the figures.

    Keys: ``config``, ``loads``, ``live_ms`` (per load [ms] from the frame's load event to live
    plots; None: not within :data:`LOAD_TIMEOUT_S`), ``live_ms_median``, ``live_ms_max`` (None if
    any load failed), ``target_live_ms``, ``frame_failures`` (lines of the server's log),
    ``probe`` (the host's bare loop before), ``host_steal_share`` (during the loads), ``passed``.
    """
    from server.config import load_config

    if not MIN_LOADS <= loads <= MAX_LOADS:
        raise ValueError(f"loads: {loads} must be in [{MIN_LOADS}, {MAX_LOADS}]")
    if not CHROMIUM.exists():
        raise RuntimeError(f"{CHROMIUM} is missing: scripts/ensure-chromium.sh installs Debian's chromium")
    config = Path(config).resolve()
    cfg = load_config(config)
    if not cfg.server.console.enabled:
        raise ValueError(f"{config}: server.console.enabled is false: there is no console to load")
    probe = probe_host(cfg.sample_period_s, PROBE_S, cfg.loop.realtime_priority)
    with tempfile.TemporaryDirectory(prefix="arcsync-bench-console-") as tmp:
        workdir = Path(tmp)
        server = start_server(copy_config(config, workdir), secrets.token_urlsafe(24), log_path=workdir / "server.log")
        try:
            wait_healthy(server)
            wait_start_probe(server)
            steal_start_s, t0 = host_steal_s(), time.perf_counter()
            times = asyncio.run(_load_times(server.url, loads))
            steal = steal_share(host_steal_s() - steal_start_s, time.perf_counter() - t0)
        finally:
            stop_server(server)
        log = server.log_path.read_text(errors="replace")
    answered = [t for t in times if t is not None]
    complete = len(answered) == len(times)
    failures = log.count(FRAME_FAILURE)
    return {
        "config": str(config),
        "loads": loads,
        "live_ms": times,
        "live_ms_median": statistics.median(answered) if answered else None,
        "live_ms_max": max(answered) if complete and answered else None,
        "target_live_ms": TARGET_LIVE_MS,
        "frame_failures": failures,
        "probe": probe,
        "host_steal_share": steal,
        "passed": complete and max(answered) <= TARGET_LIVE_MS and failures == 0,
    }


def format_console_bench(figures: dict[str, Any]) -> str:
    """The figures as a few readable lines, the host's beside them."""

    def ms(value: float | None) -> str:
        return "none" if value is None else f"{value:.0f}"

    probe = figures["probe"]
    lines = [
        f"console: {figures['loads']} watcher page loads, ms from the frame's load to live plots ({figures['config']})",
        f"  per load   {', '.join(ms(t) for t in figures['live_ms'])}",
        f"  median {ms(figures['live_ms_median'])} ms   max {ms(figures['live_ms_max'])} ms   "
        f"target <= {figures['target_live_ms']:.0f} ms",
        f"  'publishing a frame failed' in the server's log: {figures['frame_failures']}",
        f"  host: bare loop p99 |period - T| {probe['p99_jitter_us']:.1f} µs, late {100 * probe['late_share']:.3f} % "
        f"(before); hypervisor steal {100 * figures['host_steal_share']:.2f} % (during)",
        "  passed" if figures["passed"] else "  FAILED",
    ]
    return "\n".join(lines)
