"""The service benchmark's result as a plain-text table, the conditions side by side."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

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
    missing_figures,
)
from server.bench.service_load import MAX_IN_FLIGHT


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

    def pct_of(key: str) -> Callable[[dict[str, Any]], str]:
        return lambda ph: _fmt(100 * ph[key], ".3f", " %") if key in ph else "-"

    def points(key: str) -> Callable[[dict[str, Any]], str]:
        return lambda ph: _fmt(100 * ph[key], "+.3f", " pp") if key in ph else "-"

    def share(key: str, spec: str = ".0f") -> Callable[[dict[str, Any]], str]:
        return lambda ph: _fmt(100 * ph[key], spec, " %")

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
        ("late periods, share of cycles", "", pct_of("loop_late_share"), ""),
        ("bare-loop probe: late periods", "", pct_of("probe_late_share"), ""),
        ("bare-loop probe: p99 |period - T|", "", plain("probe_p99_jitter_us", ".1f", " µs"), ""),
        (
            "late periods over the probe's",
            "loop_late_share_over_probe",
            points("loop_late_share_over_probe"),
            f"≤ +{100 * TARGET_LATE_OVER_PROBE:g} pp",
        ),
        ("overruns (> 2 periods behind)", "", lambda ph: f"{ph['overruns']}", ""),
        (
            "controller compute p99, histogram bound",
            "p99_compute_us_bound",
            bound("p99_compute_us_bound", ".0f", " µs"),
            f"≤ {TARGET_COMPUTE_US:g} µs (2 %)",
        ),
        ("controller compute p99, max of 1 s samples", "", plain("sampled_p99_compute_us_max", ".1f", " µs"), ""),
        ("controller compute p50, histogram bound", "", bound("p50_compute_us_bound", ".0f", " µs"), ""),
        (
            "loop busy p99 without the HAL, histogram bound",
            "p99_busy_us_bound",
            bound("p99_busy_us_bound", ".0f", " µs"),
            f"≤ {TARGET_BUSY_US:g} µs (5 %)",
        ),
        ("loop busy p99 without the HAL, max of 1 s samples", "", plain("sampled_p99_busy_us_max", ".1f", " µs"), ""),
        ("loop busy p50 without the HAL, histogram bound", "", bound("p50_busy_us_bound", ".0f", " µs"), ""),
        ("sim plant (inside the HAL) p99, max of 1 s samples", "", plain("sampled_p99_hal_us_max", ".1f", " µs"), ""),
        ("GET /api/state p50", "", plain("state_p50_ms", ".2f", " ms"), ""),
        ("GET /api/state p99", "state_p99_ms", plain("state_p99_ms", ".2f", " ms"), f"≤ {TARGET_STATE_P99_MS:g} ms"),
        ("GET /api/state timed", "", lambda ph: f"{ph['state_requests']}", ""),
        (
            "other endpoints p99, the worst",
            "other_p99_ms_max",
            lambda ph: (
                "-"
                if ph.get("other_p99_worst_path") is None
                else (f"{_fmt(ph['other_p99_ms_max'], '.1f', ' ms')} ({ph['other_p99_worst_path']})")
            ),
            f"≤ {TARGET_OTHER_P99_MS:g} ms each",
        ),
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
        ("CPU stolen by the hypervisor (of all CPUs)", "", share("host_steal_share", ".2f"), ""),
        ("bare-loop probe: CPU stolen by the hypervisor", "", share("probe_host_steal_share", ".2f"), ""),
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
    out = [head, _probe_line(result.get("probe")), line(header), rule, *(line(r) for r in rows), rule]
    # Every failed verdict is named, by its row's label (or its key, should one have no row).
    labels = {key: label for label, key, _fn, _t in specs if key}
    failed = [
        f"{labels.get(key, key)} ({name})"
        for name, v in zip(names, verdicts, strict=True)
        for key, ok in v.items()
        if not ok
    ]
    frame_failures = result.get("frame_failures", 0)
    out.append(f"console frames that raised ('publishing a frame failed' in the server's log): {frame_failures}")
    if frame_failures:
        failed.append("console frames that raised")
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


def _probe_line(probe: dict[str, Any] | None) -> str:
    """The bare-loop probe of the same run in one line (pooled; the late share before and after)."""
    if not probe or not probe.get("periods"):
        why = "; ".join((probe or {}).get("errors", []))
        return f"bare-loop probe: MISSING (the late-period verdict fails without it){': ' + why if why else ''}"
    halves = "/".join(_fmt(100 * probe[h]["late_share"], ".3f") for h in ("before", "after") if h in probe)
    return (
        f"bare-loop probe (the loop's timing, no work; {probe.get('seconds', math.nan):g} s, half before the "
        f"server, half after): {probe['periods']} periods, |period - T| p50 / p99 / p99.9 / max "
        f"{_fmt(probe['p50_jitter_us'], '.1f')} / {_fmt(probe['p99_jitter_us'], '.1f')} / "
        f"{_fmt(probe['p999_jitter_us'], '.1f')} / {_fmt(probe['max_jitter_us'], '.1f')} µs, late periods "
        f"{_fmt(100 * probe['late_share'], '.3f', ' %')} (before/after {halves} %), SCHED_FIFO "
        f"{'yes' if probe['realtime'] else 'NO'}"
    )
