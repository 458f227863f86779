"""The bare-loop probe (``arcsync bench latency``): what this host alone does to the loop's timing.

The probe is the control loop with nothing in its period: in a process of its own
(:func:`server.loop.timing.probe_starts`, whose module imports next to nothing) it takes the loop's
scheduling (SCHED_FIFO at ``loop.realtime_priority`` when granted, the cyclic garbage
collector off) and keeps time with the loop's own wait (:mod:`server.loop.timing`: sleep until
300 µs before each deadline, then spin; more than a period behind, restart the schedule).  Each
period is timed start to start, as the loop times its own, and the figures are those the loop
reports: |period − T| percentiles [µs], late periods (longer than 1.5 T, the loop's definition)
and overruns.  Whatever the loop adds beyond these figures is the loop's; the rest is the host's
(LinuxCNC's ``latency-test`` plays the same part there).

Used by ``bench latency``, by ``bench service`` and ``bench canopen`` (a probe in the same run,
beside the loop's figures, which are judged by what the loop adds over it), and by ``serve``,
which probes the host for 1 s as soon as it listens and warns when the p99 is above 20 % of the
period.
"""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ArcsyncError, ParameterError
from server.loop.timing import LATE_FACTOR

FloatArray = NDArray[np.float64]

MIN_PERIOD_S = 5e-5
"""The shortest period the probe takes [s] (20 kHz)."""
MAX_PERIOD_S = 0.1
"""The longest period the probe takes [s] (10 Hz)."""
MIN_SECONDS = 0.1
"""The shortest probe [s]."""
MAX_SECONDS = 3600.0
"""The longest probe [s]."""
WARN_SHARE = 0.2
"""``serve`` warns when the probe's p99 |period − T| is above this share of the period T."""
SERVE_PROBE_S = 1.0
"""How long ``serve`` probes the host while it starts [s]."""
WARN_SHARE_ENV = "ARCSYNC_LATENCY_WARN_SHARE"
"""A test hook: ``serve``'s warning threshold as a share of the period, instead of :data:`WARN_SHARE`."""
SERVE_PROBE_ENV = "ARCSYNC_LATENCY_PROBE_S"
"""A test hook: the length of ``serve``'s start-up probe [s], instead of :data:`SERVE_PROBE_S`."""

PROBE_SLACK_S = 30.0
"""The probe's process may take this much longer than its periods before it is given up [s]."""
PROBE_MODULE = "server.loop.timing"
"""The module the probe's process runs (``python -m``)."""
ROOT = Path(__file__).resolve().parents[2]
"""The project root, where the probe's process starts (``python -m server.loop.timing``)."""

log = logging.getLogger("arcsync.latency")


class ProbeError(ArcsyncError):
    """The probe's process did not run or did not answer."""


@dataclass(frozen=True)
class ProbeRun:
    """What one probe measured: its periods, start to start [s] (n,), and how it was scheduled."""

    period_s: float
    """The target period T [s]."""
    periods_s: FloatArray
    realtime: bool
    """Whether SCHED_FIFO was granted."""
    priority: int
    """The SCHED_FIFO priority asked for (0: none)."""
    overruns: int
    """Waits that found the clock more than a period past their deadline (the schedule restarted)."""


def check_probe_args(period_s: float, seconds: float) -> None:
    """Refuse a period or a length the probe cannot run (NaN and inf included): ParameterError."""
    if not (math.isfinite(period_s) and MIN_PERIOD_S <= period_s <= MAX_PERIOD_S):
        raise ParameterError(f"period_s: {period_s} must be in [{MIN_PERIOD_S:g}, {MAX_PERIOD_S:g}] s")
    if not (math.isfinite(seconds) and MIN_SECONDS <= seconds <= MAX_SECONDS):
        raise ParameterError(f"seconds: {seconds} must be in [{MIN_SECONDS:g}, {MAX_SECONDS:g}] s")


def run_probe(period_s: float, seconds: float, priority: int) -> ProbeRun:
    """``seconds`` [s] of the loop's timing at ``period_s`` [s] with no work, at SCHED_FIFO
    ``priority`` when granted, in a fresh process of its own (``python -m server.loop.timing``:
    :func:`server.loop.timing.probe_starts`), so that its scheduling is the loop's and nothing of
    this process runs in its time.  The process imports next to nothing before it starts timing.

    Raises :class:`ProbeError` if it fails.  Blocks until it is done (``seconds`` and a little)."""
    return finish_probe(start_probe(period_s, seconds, priority), period_s, seconds, priority)


def start_probe(period_s: float, seconds: float, priority: int) -> subprocess.Popen[bytes]:
    """The probe's process of :func:`run_probe`, started; :func:`finish_probe` waits for it."""
    check_probe_args(period_s, seconds)
    n_periods = max(2, round(seconds / period_s))
    command = [sys.executable, "-m", PROBE_MODULE, repr(period_s), str(n_periods), str(priority)]
    command.append(str(os.getpid()))  # the probe dies with this process (Linux), never spins on alone
    # From the project root, so that ``-m`` finds the package wherever the caller runs.
    return subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def finish_probe(proc: subprocess.Popen[bytes], period_s: float, seconds: float, priority: int) -> ProbeRun:
    """Wait for a probe's process (:func:`start_probe`) and read its periods; :class:`ProbeError`
    if it fails or takes :data:`PROBE_SLACK_S` longer than its periods (it is killed then)."""
    try:
        out, err = proc.communicate(timeout=seconds + PROBE_SLACK_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    head, _, body = out.partition(b"\n")
    try:
        meta = json.loads(head)
        starts = np.frombuffer(body, dtype=np.float64)
        if proc.returncode != 0 or starts.size != meta["n"]:
            raise ValueError(f"exit code {proc.returncode}, {starts.size} of {meta['n']} period starts")
    except (ValueError, KeyError, TypeError) as exc:
        stderr = err.decode("utf-8", "replace")[-500:]
        raise ProbeError(f"latency probe: the probe process failed ({exc}): {stderr}") from None
    return ProbeRun(period_s, np.diff(starts), bool(meta["realtime"]), priority, int(meta["overruns"]))


def is_probe_process(pid: int) -> bool:
    """Whether process ``pid`` is a probe's (:func:`start_probe`), from ``/proc`` (False if gone)."""
    try:
        return PROBE_MODULE.encode() in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False


def host_steal_s() -> float:
    """CPU time [s] the hypervisor gave to others while this machine's CPUs wanted to run, so
    far, summed over the CPUs (``/proc/stat``'s steal column); ``nan`` where there is none.

    The host's own share of a stretch of time: a period whose vCPU was stolen is late, or busy
    for longer, for reasons no code here can change."""
    try:
        with open("/proc/stat", encoding="ascii") as stat:
            fields = stat.readline().split()
        # "cpu user nice system idle iowait irq softirq steal ...": steal is the 8th count.
        return int(fields[8]) / os.sysconf("SC_CLK_TCK") if fields[0] == "cpu" else math.nan
    except (OSError, ValueError, IndexError):
        return math.nan


def steal_share(steal_s: float, seconds: float) -> float:
    """``steal_s`` [s] of :func:`host_steal_s`'s count over ``seconds`` [s] of wall time, as a share
    of all this machine's CPUs (0 to 1)."""
    return steal_s / (seconds * (os.cpu_count() or 1))


def host_load() -> list[float]:
    """The 1, 5 and 15 min load averages (runnable processes), or nan where there are none."""
    try:
        return list(os.getloadavg())
    except OSError:
        return [math.nan] * 3


def summarise_probe(runs: list[ProbeRun]) -> dict[str, Any]:
    """The figures of one or more probe runs at the same period, pooled.

    Keys: ``period_s``, ``periods``, ``realtime`` (granted in every run), ``priority``,
    ``p50_jitter_us``, ``p99_jitter_us``, ``p999_jitter_us``, ``max_jitter_us`` (|period − T|
    [µs]), ``late_periods`` and ``late_share`` (periods > 1.5 T, count and share of all; the
    loop's own definition), ``overruns``.  No periods at all: the figures are NaN."""
    period_s = runs[0].period_s
    periods = np.concatenate([r.periods_s for r in runs])
    dev_us = np.abs(periods - period_s) * 1e6
    late = int(np.count_nonzero(periods > LATE_FACTOR * period_s))

    def pct(q: float) -> float:
        return float(np.percentile(dev_us, q)) if dev_us.size else math.nan

    return {
        "period_s": period_s,
        "periods": int(periods.size),
        "realtime": all(r.realtime for r in runs),
        "priority": runs[0].priority,
        "p50_jitter_us": pct(50.0),
        "p99_jitter_us": pct(99.0),
        "p999_jitter_us": pct(99.9),
        "max_jitter_us": float(dev_us.max()) if dev_us.size else math.nan,
        "late_periods": late,
        "late_share": late / periods.size if periods.size else math.nan,
        "overruns": sum(r.overruns for r in runs),
    }


def probe_host(period_s: float, seconds: float, priority: int) -> dict[str, Any]:
    """One probe in its own process with the host's load around it: :func:`summarise_probe`'s figures
    plus ``seconds``, ``cpus``, ``loadavg_start`` and ``loadavg_end``."""
    load_start = host_load()
    figures = summarise_probe([run_probe(period_s, seconds, priority)])
    figures.update(seconds=seconds, cpus=os.cpu_count(), loadavg_start=load_start, loadavg_end=host_load())
    return figures


def run_latency_bench(config: Path, seconds: float, period_s: float | None = None) -> dict[str, Any]:
    """``bench latency``: the probe at the config's period (or ``period_s`` [s]) and its
    ``loop.realtime_priority`` for ``seconds`` [s]; :func:`probe_host`'s figures and ``config``."""
    from server.config import load_config

    cfg = load_config(config)
    period = cfg.sample_period_s if period_s is None else period_s
    check_probe_args(period, seconds)
    figures = probe_host(period, seconds, cfg.loop.realtime_priority)
    figures["config"] = str(config)
    figures["warn_share"] = WARN_SHARE
    return figures


def exceeds_bound(figures: dict[str, Any], share: float = WARN_SHARE) -> bool:
    """Whether the probe's p99 |period − T| is above ``share`` of the period (a NaN p99 is not)."""
    return bool(figures["p99_jitter_us"] > share * figures["period_s"] * 1e6)


def host_warning(figures: dict[str, Any], share: float = WARN_SHARE) -> str:
    """The plain words of a probe over its bound: the p99, the period, the bound, what follows."""
    period_us = figures["period_s"] * 1e6
    return (
        f"this host's bare loop (the loop's own timing, no work) measured p99 |period - T| "
        f"{figures['p99_jitter_us']:.0f} µs at a period T of {period_us:g} µs, above the bound of "
        f"{100 * share:g} % of the period ({share * period_us:g} µs); late periods "
        f"{100 * figures['late_share']:.3f} %, SCHED_FIFO {'yes' if figures['realtime'] else 'no'}. "
        f"The loop's timing figures (jitter, late periods) will be this host's, not the loop's own"
    )


def format_latency(figures: dict[str, Any]) -> str:
    """``bench latency``'s table."""
    period_us = figures["period_s"] * 1e6
    lines = [
        f"bare-loop probe: {figures['seconds']:g} s at a period of {period_us:g} µs, "
        f"SCHED_FIFO {'yes' if figures['realtime'] else 'NO (normal scheduling)'} "
        f"(priority {figures['priority']}); {figures['cpus']} CPUs, load average "
        f"{figures['loadavg_start'][0]:.2f} at start, {figures['loadavg_end'][0]:.2f} at end",
        f"  periods                   {figures['periods']}",
        "  |period - T| p50 / p99 / p99.9 / max   "
        f"{figures['p50_jitter_us']:.1f} / {figures['p99_jitter_us']:.1f} / "
        f"{figures['p999_jitter_us']:.1f} / {figures['max_jitter_us']:.1f} µs",
        f"  late periods (> {LATE_FACTOR:g} T)    {figures['late_periods']} ({100 * figures['late_share']:.3f} %)",
        f"  overruns (> 1 period behind, schedule restarted)   {figures['overruns']}",
    ]
    share = figures.get("warn_share", WARN_SHARE)
    if exceeds_bound(figures, share):
        lines.append(f"WARNING: {host_warning(figures, share)}")
    else:
        lines.append(f"p99 within {100 * share:g} % of the period ({share * period_us:g} µs)")
    return "\n".join(lines)


def _env_float(name: str, default: float, low: float, high: float) -> float:
    """A test hook's value from the environment, bounded; the default when unset or out of bounds."""
    text = os.environ.get(name)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not low <= value <= high:
        log.warning("%s: %r must be a number in [%g, %g]; using %g", name, text, low, high, default)
        return default
    return value


def start_serve_probe(period_s: float, priority: int) -> threading.Thread:
    """``serve``'s probe, started once the server listens (so it does not delay the start-up): a
    thread that probes the host for :data:`SERVE_PROBE_S` in a process of its own and logs the
    figures, and a WARNING (:func:`host_warning`) if the p99 is above :data:`WARN_SHARE` of
    ``period_s``.  Returns the (daemon) thread, started."""
    _log_to_stderr()
    seconds = _env_float(SERVE_PROBE_ENV, SERVE_PROBE_S, MIN_SECONDS, 60.0)
    share = _env_float(WARN_SHARE_ENV, WARN_SHARE, 0.0, 1.0)

    def probe() -> None:
        try:
            # Should the server stop first, its probe dies with it (start_probe) rather than spin on alone.
            proc = start_probe(period_s, seconds, priority)
            figures = summarise_probe([finish_probe(proc, period_s, seconds, priority)])
        except Exception as exc:  # a probe that cannot run must not stop the server
            log.warning("latency probe: could not probe the host (%r)", exc)
            return
        log.info(
            "latency probe: %g s at %g µs: p99 |period - T| %.0f µs, max %.0f µs, late periods %.3f %%, SCHED_FIFO %s",
            seconds,
            period_s * 1e6,
            figures["p99_jitter_us"],
            figures["max_jitter_us"],
            100 * figures["late_share"],
            "yes" if figures["realtime"] else "no",
        )
        if exceeds_bound(figures, share):
            log.warning("latency probe: %s", host_warning(figures, share))

    thread = threading.Thread(target=probe, name="latency-probe", daemon=True)
    thread.start()
    return thread


def _log_to_stderr() -> None:
    """The probe's log lines on stderr, in the loop's format, whatever the API process configures
    (it sets up no root handler, so without this an INFO line would be dropped)."""
    if not log.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False
