"""The CANopen benchmark: the reference move through REST on emulated CiA 402 drives against the sim HAL.

For each loop rate (500 Hz, the canopen config's own, and 250 Hz) two real ``arcsync serve``
processes run one after the other on ``configs/canopen-virtual.yaml``: once as it is (three
emulated drives on the virtual bus, the CANopen master, the one-period command lag and its
compensation) and once with ``hal.kind: sim`` (the same plant draw, controller and estimator,
commands applied at once).  Each is enabled and given the same moves: 30 mm cycloidal moves
of 1 s, alternately to 30 mm and back to 0 mm, one every 1.5 s.  From each move's metrics (the
``/api/moves`` record) the figures are the mean and the worst over moves of the max tracking
and max synchronisation errors (and the mean of their RMS), over the same first moves on both
HALs, and the ratio canopen / sim.  A third server, the sim HAL with ``sim.command_lag_cycles: 1``
(the same plant and the same one-period lag and compensation, no bus), gives a second ratio:
what the CANopen path costs beyond the lag itself.  The max synchronisation error moves in steps of a third of
an encoder count (5 µm), a step of 20-30 % of its value here: the RMS figures are the smoother.  The canopen runs
last ``seconds`` (default 60) and report the late-TPDO cycles over all SYNC cycles of the run.

Targets: on the canopen HAL max tracking < 0.4 mm and max synchronisation < 0.2 mm (the
paper's spec) on every move, both means within 20 % of the sim HAL's at the same rate;
late-TPDO cycles ≤ 0.1 % at 500 Hz and none at 250 Hz.  A server that reports no bus counters
fails the late-TPDO verdict (``meets.bus_counters`` false): missing counters are not zero.

Before each rate's canopen run, the bare-loop probe (:mod:`server.bench.latency`: the loop's own
timing and scheduling, no work, no bus, in a process of its own) measures what this host alone
does to a loop at that period, so that the loop's jitter and late periods can be read against the
host's (``host`` per rate): the loop's late periods in the canopen run may exceed the probe's by
at most 0.05 percentage points (``meets.loop_late_over_host``; no probe fails it).

250 Hz needs its own tuning (``RATE_TUNING``): the reference observer bandwidth makes the
discrete observer unstable there (gain 2ωTs = 3 at 60 Hz), and a command lag of 4 ms needs a
gentler K and robust term (found by the same sweep as the config's 500 Hz values: a
one-period-delayed sim HAL against the undelayed one).  The sim run at that rate gets the same
tuning, so the comparison holds.
"""

from __future__ import annotations

import math
import secrets
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import yaml

from arcsync_core.errors import ArcsyncError
from server.bench.latency import ProbeError, run_probe, summarise_probe
from server.bench.launcher import copy_config, running_server
from server.config import load_config

RATES_HZ = (500.0, 250.0)
"""The loop rates compared [Hz]."""
RATE_TUNING: dict[float, dict[str, Any]] = {
    250.0: {
        "velocity_estimator.bandwidth_hz": 25.0,
        "controllers.arc.k_v_s_mm": [0.15, 0.15, 0.15],
        "controllers.ac.k_v_s_mm": [0.15, 0.15, 0.15],
        "controllers.arc.epsilon_theta1": [128.0] * 3,
        "controllers.arc.epsilon_theta2": [5120.0] * 3,
        "controllers.arc.epsilon_d": [512.0] * 3,
    },
}
"""Config changes per rate on top of the rate itself (dotted paths)."""
MOVE_EVERY_S = 1.5
"""A move is queued every this many seconds [s]; each takes 1 s, then settles."""
MOVE_TARGETS_MM = (30.0, 0.0)
TARGET_TRACKING_MM = 0.4
TARGET_SYNC_MM = 0.2
TARGET_RATIO = 1.2
TARGET_LATE_SHARE = {500.0: 0.001, 250.0: 0.0}
HOST_PROBE_S = 5.0
"""Length of the bare-loop probe before each rate [s]."""
TARGET_LATE_OVER_HOST = 0.0005
"""The loop's late-period share in a canopen run may exceed the bare-loop probe's by at most this
(0.05 percentage points): the loop is judged by what it adds over the platform."""


class CanopenBenchError(ArcsyncError):
    """A server under test did not start or did not answer as the benchmark needs."""


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    node = data
    *path, last = dotted.split(".")
    for key in path:
        node = node.setdefault(key, {})
    node[last] = value


def bench_config(source: Path, folder: Path, rate_hz: float, hal: str, lag_cycles: int = 0) -> Path:
    """A copy of ``source`` in ``folder`` at ``rate_hz`` on ``hal`` (canopen or sim; the sim HAL
    with ``lag_cycles`` of command lag), REST only."""
    data = yaml.safe_load(source.read_text(encoding="utf-8"))
    _set(data, "sample_period_s", 1.0 / rate_hz)
    for dotted, value in RATE_TUNING.get(rate_hz, {}).items():
        _set(data, dotted, value)
    _set(data, "hal.kind", hal)
    if hal == "sim":
        _set(data, "sim.command_lag_cycles", lag_cycles)
    _set(data, "server.data_dir", "data")
    _set(data, "server.console.enabled", False)
    eds = data.get("hal", {}).get("canopen", {}).get("eds_file")
    if eds is not None and not Path(eds).is_absolute():
        _set(data, "hal.canopen.eds_file", str((source.parent / eds).resolve()))
    path = folder / f"{hal}{'-lag' if lag_cycles else ''}-{rate_hz:g}hz.yaml"
    path.write_text(yaml.safe_dump(data, allow_unicode=True), encoding="utf-8")
    return path


def host_latency(period_s: float, seconds: float = HOST_PROBE_S, priority: int = 50) -> dict[str, Any]:
    """What this host does to an empty loop at ``period_s`` [s] over ``seconds`` [s], with the loop's
    own timing and scheduling at ``priority`` (:mod:`server.bench.latency`): jitter |period - target|
    percentiles [µs], the late periods (over 1.5 × target) and whether SCHED_FIFO was granted."""
    return summarise_probe([run_probe(period_s, seconds, priority)])


def loop_over_host_verdict(canopen: dict[str, Any], host: dict[str, Any] | None) -> bool:
    """Whether the loop's late periods in a canopen run are at most the host's bare loop's
    + :data:`TARGET_LATE_OVER_HOST`; a missing probe or loop figure fails (NaN compares false)."""
    loop_share = canopen.get("loop_late_share", math.nan)
    host_share = (host or {}).get("late_share", math.nan) if (host or {}).get("periods") else math.nan
    return bool(loop_share <= host_share + TARGET_LATE_OVER_HOST)


def _run_moves(client: httpx.Client, headers: dict[str, str], seconds: float) -> list[dict[str, Any]]:
    """Enable, queue moves every MOVE_EVERY_S for ``seconds``, return each finished move's record."""
    r = client.post("/api/enable", headers=headers)
    if r.status_code != 200:
        raise CanopenBenchError(f"enable: HTTP {r.status_code}: {r.text}")
    ids = []
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        due = t0 + k * MOVE_EVERY_S
        time.sleep(max(0.0, due - time.monotonic()))
        body = {"targets_mm": [MOVE_TARGETS_MM[k % 2]] * 3, "profile": "cycloidal", "duration_s": 1.0}
        r = client.post("/api/moves", json=body, headers=headers)
        if r.status_code != 202:
            raise CanopenBenchError(f"moves: HTTP {r.status_code}: {r.text} (state {client.get('/api/state').text})")
        ids.append(r.json()["id"])
        k += 1
    moves = []
    deadline = time.monotonic() + 10.0
    for move_id in ids:
        while True:
            move = client.get(f"/api/moves/{move_id}").json()
            if move["state"] in ("done", "aborted", "failed") or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        moves.append(move)
    return moves


def run_condition(config: Path, seconds: float) -> dict[str, Any]:
    """One server on ``config``: its moves' figures and, on canopen, the bus counters."""
    token = secrets.token_hex(16)
    headers = {"Authorization": f"Bearer {token}"}
    with tempfile.TemporaryDirectory(prefix="arcsync-bench-canopen-") as tmp:
        workdir = Path(tmp)
        with (
            running_server(copy_config(config, workdir), token, log_path=workdir / "server.log") as server,
            httpx.Client(base_url=server.url, timeout=10.0) as client,
        ):
            moves = _run_moves(client, headers, seconds)
            state = client.get("/api/state").json()
    done = [m for m in moves if m["state"] == "done" and m.get("metrics")]
    out: dict[str, Any] = {
        "moves": len(moves),
        "moves_done": len(done),
        "tracking_mm": [m["metrics"]["max_tracking_error_mm"] for m in done],
        "sync_mm": [m["metrics"]["max_sync_error_mm"] for m in done],
        "rms_tracking_mm": [m["metrics"]["rms_tracking_error_mm"] for m in done],
        "rms_sync_mm": [m["metrics"]["rms_sync_error_mm"] for m in done],
        "final_state": state["state"],
        "fault": state.get("fault"),
    }
    summarise(out, len(done))
    if "bus" in state:
        bus = state["bus"]
        out["cycles"] = bus["cycles"]
        out["late_tpdo_cycles"] = bus["late_tpdo_cycles"]
        out["longest_late_run"] = bus["longest_late_run"]
    loop = state.get("loop", {})
    for key in ("p99_jitter_us", "late_periods", "overruns"):
        if key in loop:
            out[f"loop_{key}"] = loop[key]
    if "cycles" in loop:
        out["loop_late_share"] = loop.get("late_periods", 0) / max(1, loop["cycles"])
    return out


def summarise(condition: dict[str, Any], n: int) -> None:
    """Mean and worst of the per-move maxima over the first ``n`` moves (the same moves on both HALs)."""
    for key in ("tracking", "sync", "rms_tracking", "rms_sync"):
        values = condition[f"{key}_mm"][:n]
        condition[f"{key}_mean_mm"] = sum(values) / len(values) if values else math.nan
        condition[f"{key}_max_mm"] = max(values, default=math.nan)
    condition["moves_compared"] = n


def late_tpdo_verdict(canopen: dict[str, Any], rate_hz: float) -> tuple[bool, float, bool]:
    """(counters present, late-TPDO share of SYNC cycles, within TARGET_LATE_SHARE) of a canopen run.

    No counters (a server that reports none, a HAL that is not canopen, zero cycles) fails: a
    missing count is not a count of zero.  The share is NaN then."""
    present = bool(canopen.get("cycles")) and isinstance(canopen.get("late_tpdo_cycles"), int)
    if not present:
        return False, math.nan, False
    share = canopen["late_tpdo_cycles"] / canopen["cycles"]
    return True, share, share <= TARGET_LATE_SHARE[rate_hz]


def run_canopen_bench(
    config: Path, seconds: float = 60.0, sim_seconds: float = 15.0, probe_seconds: float = HOST_PROBE_S
) -> dict[str, Any]:
    """Every rate of RATES_HZ: the host's bare loop for ``probe_seconds``, canopen for ``seconds``,
    then sim for ``sim_seconds`` (the same first moves)."""
    figures: dict[str, Any] = {"config": str(config), "seconds": seconds, "rates": {}}
    priority = load_config(config).loop.realtime_priority  # the loop's own scheduling
    with tempfile.TemporaryDirectory(prefix="arcsync-bench-configs-") as tmp:
        folder = Path(tmp)
        for rate in RATES_HZ:
            try:
                host: dict[str, Any] | None = host_latency(1.0 / rate, probe_seconds, priority)  # alone: no server runs
            except ProbeError as exc:
                host, figures.setdefault("host_errors", {})[f"{rate:g}"] = None, str(exc)  # the verdict fails
            canopen = run_condition(bench_config(config, folder, rate, "canopen"), seconds)
            sim = run_condition(bench_config(config, folder, rate, "sim"), min(seconds, sim_seconds))
            lagged = run_condition(bench_config(config, folder, rate, "sim", lag_cycles=1), min(seconds, sim_seconds))
            n = min(canopen["moves_done"], sim["moves_done"], lagged["moves_done"])
            # The ratios compare the same moves; the spec is checked on every canopen move.
            spec_ok = (
                max(canopen["tracking_mm"], default=math.inf) < TARGET_TRACKING_MM
                and max(canopen["sync_mm"], default=math.inf) < TARGET_SYNC_MM
            )
            summarise(canopen, n)
            summarise(sim, n)
            summarise(lagged, n)
            keys = (
                "tracking_mean_mm",
                "sync_mean_mm",
                "tracking_max_mm",
                "sync_max_mm",
                "rms_tracking_mean_mm",
                "rms_sync_mean_mm",
            )
            ratios = {key: canopen[key] / sim[key] if sim[key] else math.nan for key in keys}
            # The same plant and the same one-period lag without the bus: what CANopen itself costs.
            lag_ratios = {key: canopen[key] / lagged[key] if lagged[key] else math.nan for key in keys}
            counters, late_share, late_ok = late_tpdo_verdict(canopen, rate)
            figures["rates"][f"{rate:g}"] = {
                "canopen": canopen,
                "sim": sim,
                "sim_lagged": lagged,
                "ratios": ratios,
                "lag_ratios": lag_ratios,
                "late_share": late_share,
                "host": host,
                "meets": {
                    "spec": spec_ok and canopen["moves_done"] == canopen["moves"] and n > 0,
                    "within_20_percent": ratios["tracking_mean_mm"] <= TARGET_RATIO
                    and ratios["sync_mean_mm"] <= TARGET_RATIO,
                    "late_tpdo": late_ok,
                    "bus_counters": counters,
                    "loop_late_over_host": loop_over_host_verdict(canopen, host),
                },
            }
    return figures


def format_canopen_bench(figures: dict[str, Any]) -> str:
    """A readable table: per rate, canopen and sim side by side with the ratio."""
    lines = [f"reference move through REST, {figures['config']}, canopen runs of {figures['seconds']:g} s"]
    for rate, f in figures["rates"].items():
        c, s, r, lg, lr = f["canopen"], f["sim"], f["ratios"], f["sim_lagged"], f["lag_ratios"]
        lines.append(f"\n{rate} Hz                      canopen        sim    ratio   sim+lag    ratio")
        for key, label in (
            ("tracking_mean_mm", "max tracking, mean [mm]"),
            ("tracking_max_mm", "max tracking, worst [mm]"),
            ("sync_mean_mm", "max sync, mean [mm]"),
            ("sync_max_mm", "max sync, worst [mm]"),
            ("rms_tracking_mean_mm", "RMS tracking, mean [mm]"),
            ("rms_sync_mean_mm", "RMS sync, mean [mm]"),
        ):
            lines.append(
                f"  {label:25} {c[key]:8.4f}   {s[key]:8.4f}   {r[key]:6.3f}   {lg[key]:8.4f}   {lr[key]:6.3f}"
            )
        lines.append(
            f"  {'moves done':25} {c['moves_done']:>4}/{c['moves']:<4} {s['moves_done']:>4}/{s['moves']:<4}"
            f"  (figures over the first {c['moves_compared']} of each)"
        )
        lines.append(
            f"  {'worst of all canopen moves':25} tracking {max(c['tracking_mm'], default=math.nan):.4f} mm, "
            f"sync {max(c['sync_mm'], default=math.nan):.4f} mm"
        )
        if f["meets"].get("bus_counters", True):
            lines.append(
                f"  late-TPDO cycles          {c['late_tpdo_cycles']} of {c['cycles']} "
                f"({100 * f['late_share']:.3f} %), longest run {c.get('longest_late_run', 0)}"
            )
        else:
            lines.append("  late-TPDO cycles          MISSING: the server reported no bus counters (verdict: fail)")
        host = f.get("host")
        if host is None:
            lines.append("  p99 jitter, late periods  bare-loop probe MISSING (the late-period verdict fails)")
        else:
            loop_jitter = c.get("loop_p99_jitter_us", math.nan)
            loop_late = 100 * c.get("loop_late_share", math.nan)
            lines.append(
                f"  p99 jitter, late periods  loop {loop_jitter:.0f} µs, {loop_late:.3f} %; this host's bare "
                f"loop {host['p99_jitter_us']:.0f} µs, {100 * host['late_share']:.3f} % (max "
                f"{host['max_jitter_us']:.0f} µs, SCHED_FIFO {'yes' if host['realtime'] else 'no'})"
            )
        m = f["meets"]
        lines.append(
            f"  meets: spec (< {TARGET_TRACKING_MM} / < {TARGET_SYNC_MM} mm) {m['spec']}, "
            f"within 20 % of sim {m['within_20_percent']}, late TPDOs {m['late_tpdo']}, "
            f"bus counters {m.get('bus_counters', True)}, late periods ≤ host's + "
            f"{100 * TARGET_LATE_OVER_HOST:g} pp {m.get('loop_late_over_host', False)}"
        )
        if c["fault"]:
            lines.append(f"  canopen fault: {c['fault']}")
    return "\n".join(lines)
