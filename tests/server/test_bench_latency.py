"""The bare-loop probe (``arcsync bench latency``) and its figures beside the loop's in the benches.

Behaviour only: the flags' checks, the shape and order of the figures of a real 1 s probe, the
late-period definition and the verdicts as functions of their inputs.  No time is asserted.
"""

from __future__ import annotations

import ast
import json
import math
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest

from server.bench.canopen import loop_over_host_verdict
from server.bench.latency import ProbeRun, exceeds_bound, host_steal_s, host_warning, summarise_probe
from server.bench.service_figures import TARGET_LATE_OVER_PROBE, missing_figures, phase_verdicts, probe_figures
from server.loop.timing import DEADLINE_PHASE, LATE_FACTOR, phased, wait_period
from tests.paths import ROOT

PROBE_KEYS = {
    "period_s",
    "periods",
    "realtime",
    "priority",
    "p50_jitter_us",
    "p99_jitter_us",
    "p999_jitter_us",
    "max_jitter_us",
    "late_periods",
    "late_share",
    "overruns",
    "seconds",
    "cpus",
    "loadavg_start",
    "loadavg_end",
    "config",
    "warn_share",
}


def arcsync(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=120, check=False
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--period-ms", "0"], "--period-ms: 0.0 must be in [0.05, 100]"),
        (["--period-ms", "-1"], "--period-ms: -1.0 must be in [0.05, 100]"),
        (["--period-ms", "nan"], "--period-ms: nan must be in [0.05, 100]"),
        (["--period-ms", "inf"], "--period-ms: inf must be in [0.05, 100]"),
        (["--period-ms", "fast"], "--period-ms: 'fast' is not a number"),
        (["--seconds", "nan"], "--seconds: nan must be in [1, 3600]"),
        (["--seconds", "0.5"], "--seconds: 0.5 must be in [1, 3600]"),
        (["--seconds=-inf"], "--seconds: -inf must be in [1, 3600]"),
    ],
)
def test_bad_latency_flags_exit_2_naming_flag_value_and_bound(args: list[str], message: str) -> None:
    out = arcsync("bench", "latency", *args)
    assert out.returncode == 2
    assert message in out.stderr
    assert out.stdout == ""


def test_the_period_flag_is_refused_on_another_bench() -> None:
    out = arcsync("bench", "service", "--period-ms", "1")
    assert out.returncode == 2
    assert "--period-ms: 1 is for bench latency only, not bench service" in out.stderr


@pytest.mark.parametrize(("period_ms", "expected_periods"), [(None, 1000), (2.0, 500)])
def test_a_one_second_probe_gives_every_figure_in_order(period_ms: float | None, expected_periods: int) -> None:
    flags = [] if period_ms is None else ["--period-ms", str(period_ms)]
    out = arcsync("bench", "latency", "--seconds", "1", "--json", *flags)
    assert out.returncode == 0, out.stderr
    figures: dict[str, Any] = json.loads(out.stdout)
    assert set(figures) >= PROBE_KEYS
    assert figures["period_s"] == pytest.approx(1e-3 if period_ms is None else period_ms * 1e-3)
    assert figures["seconds"] == 1.0 and figures["config"].endswith("reference.yaml")
    # About seconds / period periods, whatever the host (a wide margin: the count is not a timing).
    assert 0.5 * expected_periods <= figures["periods"] <= 1.5 * expected_periods
    percentiles = [figures[k] for k in ("p50_jitter_us", "p99_jitter_us", "p999_jitter_us", "max_jitter_us")]
    assert all(math.isfinite(p) for p in percentiles)
    assert 0.0 <= percentiles[0] <= percentiles[1] <= percentiles[2] <= percentiles[3]
    assert 0 <= figures["late_periods"] <= figures["periods"]
    assert figures["late_share"] == pytest.approx(figures["late_periods"] / figures["periods"])
    assert isinstance(figures["realtime"], bool) and figures["priority"] == 50  # the reference's loop priority
    assert figures["overruns"] >= 0 and figures["cpus"] >= 1
    assert len(figures["loadavg_start"]) == 3 and len(figures["loadavg_end"]) == 3


def test_the_table_names_the_figures() -> None:
    out = arcsync("bench", "latency", "--seconds", "1")
    assert out.returncode == 0, out.stderr
    labels = ("bare-loop probe: 1 s at a period of 1000 µs", "p50 / p99 / p99.9 / max", "late periods", "SCHED_FIFO")
    for text in labels:
        assert text in out.stdout


def _run(periods_s: list[float], period_s: float = 1e-3, realtime: bool = True, overruns: int = 0) -> ProbeRun:
    return ProbeRun(period_s, np.asarray(periods_s), realtime, 50, overruns)


def test_late_is_the_loops_own_definition_longer_than_one_and_a_half_periods() -> None:
    t = 1e-3
    figures = summarise_probe([_run([t, LATE_FACTOR * t, LATE_FACTOR * t + 1e-9, 3 * t])])
    assert figures["late_periods"] == 2 and figures["late_share"] == pytest.approx(0.5)
    assert figures["max_jitter_us"] == pytest.approx(2000.0)
    assert figures["p50_jitter_us"] == pytest.approx(500.0, abs=1e-3)


def test_runs_pool_into_one_set_of_figures() -> None:
    t = 1e-3
    pooled = summarise_probe([_run([t] * 99 + [2 * t], overruns=1), _run([t] * 100, realtime=False)])
    assert pooled["periods"] == 200 and pooled["late_periods"] == 1 and pooled["late_share"] == pytest.approx(0.005)
    assert pooled["overruns"] == 1 and pooled["realtime"] is False  # granted in every run, or not at all


def test_the_warning_names_the_p99_the_period_and_the_bound() -> None:
    t = 1e-3
    quiet = summarise_probe([_run([t] * 1000)])
    noisy = summarise_probe([_run([t] * 980 + [t + 300e-6] * 20)])  # p99 300 µs > 20 % of 1000 µs
    assert not exceeds_bound(quiet) and exceeds_bound(noisy)
    text = host_warning(noisy)
    for part in ("p99 |period - T| 300 µs", "period T of 1000 µs", "20 % of the period (200 µs)", "this host's"):
        assert part in text
    assert exceeds_bound(quiet | {"p99_jitter_us": 0.001}, share=0.0)  # the test hook's threshold 0
    assert not exceeds_bound(quiet | {"p99_jitter_us": math.nan})


def test_a_wait_more_than_a_period_behind_restarts_the_schedule_on_its_phase() -> None:
    now = time.perf_counter()
    deadline, overran = wait_period(now - 1.0, 1e-3)  # a second behind: no wait, no burst
    after = time.perf_counter()
    assert overran and now - 1e-3 < deadline <= after
    assert deadline == phased(after, 1e-3) or deadline == phased(now, 1e-3)
    next_deadline, overran = wait_period(deadline, 1e-3)
    assert not overran and next_deadline == pytest.approx(deadline + 1e-3, abs=1e-12)
    assert time.perf_counter() >= next_deadline


@pytest.mark.parametrize("dt_s", [1e-3, 2e-3, 5e-4])
@pytest.mark.parametrize("t_s", [0.0, 1e-4, 0.9994, 12345.6789, 86_400.0 * 30 + 0.00025])
def test_deadlines_fall_half_a_period_off_the_period_grid(t_s: float, dt_s: float) -> None:
    """Half a period from every multiple of the period, so also from the kernel's tick grid."""
    d = phased(t_s, dt_s)
    assert t_s - dt_s < d <= t_s + 1e-12
    assert (d / dt_s - DEADLINE_PHASE) == pytest.approx(round(d / dt_s - DEADLINE_PHASE), abs=1e-6)
    assert DEADLINE_PHASE == 0.5


def test_work_before_the_spin_runs_once_per_wait_and_never_on_an_overrun() -> None:
    seen: list[float] = []
    deadline, overran = wait_period(time.perf_counter(), 2e-3, seen.append)
    assert not overran and seen == [deadline]
    wait_period(time.perf_counter() - 1.0, 1e-3, seen.append)
    assert seen == [deadline]


def test_the_loop_keeps_time_with_the_shared_implementation() -> None:
    """The probe measures the loop's own wait only while the loop has no other: process.py takes
    its scheduling, its wait and its late factor from server.loop.timing and sleeps nowhere else."""
    tree = ast.parse((ROOT / "server" / "loop" / "process.py").read_text(encoding="utf-8"))
    imported = {
        alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.module == "server.loop.timing"
        for alias in node.names
    }
    assert {"set_realtime", "wait_period", "LATE_FACTOR", "quiet_gc"} <= imported
    calls = {ast.unparse(node.func) for node in ast.walk(tree) if isinstance(node, ast.Call)}
    assert "time.sleep" not in calls and "sleep" not in calls


def _phase(late_periods: int, cycles: int) -> dict[str, Any]:
    return {"late_periods": late_periods, "cycles": cycles}


def test_the_service_verdict_judges_the_loop_by_what_it_adds_over_the_probe() -> None:
    probe = {"periods": 10_000, "late_share": 0.002, "p99_jitter_us": 80.0}
    # 0.25 % against the probe's 0.2 %: within + 0.05 pp (and exactly at the bound).
    phase = _phase(25, 10_000)
    probe_figures(phase, probe)
    assert phase["loop_late_share"] == pytest.approx(0.0025) and phase["probe_late_share"] == 0.002
    assert phase["loop_late_share"] <= phase["probe_late_share"] + TARGET_LATE_OVER_PROBE
    assert phase["loop_late_share_over_probe"] == pytest.approx(0.0005)
    over = _phase(26, 10_000)
    probe_figures(over, probe)
    assert over["loop_late_share"] > over["probe_late_share"] + TARGET_LATE_OVER_PROBE


def test_a_missing_probe_fails_the_late_period_verdict() -> None:
    for probe in (None, {}, {"periods": 0, "late_share": 0.0}):
        phase = _phase(0, 10_000)
        probe_figures(phase, probe)
        assert math.isnan(phase["probe_late_share"])
        assert "probe_late_share" in missing_figures(phase)
    # phase_verdicts on a phase without the probe's keys at all: the verdict fails too.
    full = {
        "ws_target_hz": None,
        "ws_clients": 0,
        "p99_abs_period_dev_us_bound": 10.0,
        "sampled_p99_jitter_us_max": 10.0,
        "share_over_1_5ms": 0.0,
        "p99_compute_us_bound": 10.0,
        "state_p99_ms": 1.0,
        "requests_failed": 0,
        "requests_dropped": 0,
        "achieved_rps": 20.0,
        "target_rps": 20.0,
        "moves_queued": 3,
        "moves_refused": 0,
        "late_periods": 0,
        "cycles": 10_000,
    }
    assert phase_verdicts(full)["loop_late_share_over_probe"] is False
    probe_figures(full, {"periods": 10_000, "late_share": 0.0, "p99_jitter_us": 5.0})
    assert phase_verdicts(full)["loop_late_share_over_probe"] is True
    probe_figures(full, None)
    verdicts = phase_verdicts(full)
    assert verdicts["loop_late_share_over_probe"] is False and verdicts["data_complete"] is False


def test_the_canopen_verdict_judges_the_loop_against_the_host_probe() -> None:
    host = {"periods": 5000, "late_share": 0.001}
    assert loop_over_host_verdict({"loop_late_share": 0.0015}, host)
    assert not loop_over_host_verdict({"loop_late_share": 0.0016}, host)
    assert not loop_over_host_verdict({"loop_late_share": 0.0}, None)
    assert not loop_over_host_verdict({"loop_late_share": 0.0}, {"periods": 0, "late_share": 0.0})
    assert not loop_over_host_verdict({}, host)  # no loop figure either


def test_a_probe_half_that_failed_is_reported_and_none_at_all_fails_the_verdict() -> None:
    from server.bench.service import _pooled_probe
    from server.bench.service_table import _probe_line

    t = 1e-3
    one = _pooled_probe(_run([t] * 100 + [2 * t]), "latency probe: the probe process failed", t, 50)
    assert one["periods"] == 101 and one["late_periods"] == 1 and one["after"]["periods"] == 0
    assert one["errors"] == ["latency probe: the probe process failed"]
    none = _pooled_probe("no process", "no process either", t, 50)
    assert none["periods"] == 0 and math.isnan(none["late_share"]) and math.isnan(none["p99_jitter_us"])
    assert _probe_line(none).startswith("bare-loop probe: MISSING") and "no process either" in _probe_line(none)
    phase = _phase(0, 10_000)
    probe_figures(phase, none)
    assert math.isnan(phase["probe_late_share"]) and "probe_late_share" in missing_figures(phase)


def test_the_hosts_steal_time_is_read_and_only_grows() -> None:
    # This machine is a VM whose kernel counts steal; a parse of the wrong column or line would
    # give nan (refused below) or a count that can fall.
    first = host_steal_s()
    time.sleep(0.05)
    second = host_steal_s()
    assert math.isfinite(first) and 0.0 <= first <= second
