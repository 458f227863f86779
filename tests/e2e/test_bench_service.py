"""Behaviour of the service benchmark: it starts the real server, loads it, and reports every figure.

No timing is asserted: the machine is shared, so only the shape of the result is checked (every
figure present and finite, the clients did make requests and receive telemetry), never whether a
target was met.  The verdicts are checked as a function of the figures: on the measured ones, and
on the measured ones with one figure changed at a time (the verdict's input, not a mock).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import pytest

from arcsync_core.errors import ParameterError
from server.bench.service import (
    TARGET_ACHIEVED_SHARE,
    TARGET_JITTER_US,
    TARGET_OTHER_P99_MS,
    TARGET_STATE_P99_MS,
    format_service_bench,
    histogram_figures,
    missing_figures,
    phase_verdicts,
    run_service_bench,
)

PHASE_NUMBERS = (
    "duration_s",
    "cycles",
    "loop_rate_hz",
    "histogram_periods",
    "p99_abs_period_dev_us_bound",
    "periods_over_1_5ms",
    "share_over_1_5ms",
    "late_periods",
    "overruns",
    "sampled_p99_jitter_us_max",
    "sampled_p99_compute_us_max",
    "p99_compute_us_bound",
    "p99_busy_us_bound",
    "sampled_p99_hal_us_max",
    "state_samples",
    "state_requests",
    "state_p50_ms",
    "state_p99_ms",
    "state_max_ms",
    "requests_completed",
    "requests_failed",
    "requests_dropped",
    "achieved_rps",
    "ws_messages",
    "moves_queued",
    "moves_refused",
    "client_cpu_share",
    "server_api_cpu_share",
    "loop_cpu_share",
    "host_steal_share",
    "probe_host_steal_share",
    "loop_late_share",
    "probe_late_share",
    "probe_p99_jitter_us",
    "probe_periods",
    "loop_late_share_over_probe",
)


TIMING_VERDICTS = {
    "p99_abs_period_dev_us_bound",
    "sampled_p99_jitter_us_max",
    "share_over_1_5ms",
    "p99_compute_us_bound",
    "p99_busy_us_bound",
    "state_p99_ms",
    "loop_late_share_over_probe",
}
LOAD_VERDICTS = {"requests_failed", "requests_dropped", "achieved_rps", "moves_refused", "data_complete"}
WS_VERDICTS = {"ws_messages_per_s_per_client", "ws_errors"}
"""Only where WebSocket clients ran (the loaded phase)."""
OTHER_VERDICTS = {"other_p99_ms_max"}
"""Only where the paced load ran (the loaded phase): every other endpoint's p99."""


@pytest.fixture(scope="module")
def result(reference_path: Path) -> dict[str, Any]:
    # Short phases and a light load: this checks behaviour and must stay within the suite's budget.
    return run_service_bench(reference_path, seconds=3.0, rate_rps=50.0, ws_clients=1)


@pytest.mark.parametrize("phase", ["unloaded", "loaded"])
def test_every_figure_is_present_and_finite(result: dict[str, Any], phase: str) -> None:
    figures = result["phases"][phase]
    for key in PHASE_NUMBERS:
        assert isinstance(figures[key], int | float), key
        assert math.isfinite(figures[key]), f"{phase}.{key} = {figures[key]}"
    for path, lat in figures["latency_ms"].items():
        assert lat["n"] > 0 and math.isfinite(lat["p50"]) and math.isfinite(lat["p99"]), path
    expected = TIMING_VERDICTS | LOAD_VERDICTS | (WS_VERDICTS | OTHER_VERDICTS if phase == "loaded" else set())
    assert set(result["verdicts"][phase]) == expected


def test_the_hosts_steal_is_a_share_of_the_machine(result: dict[str, Any]) -> None:
    for figures in result["phases"].values():
        assert 0.0 <= figures["host_steal_share"] <= 1.0
        assert 0.0 <= figures["probe_host_steal_share"] <= 1.0
    assert result["probe"]["host_steal_share"] == result["phases"]["loaded"]["probe_host_steal_share"]


def test_the_loop_ran_and_was_counted(result: dict[str, Any]) -> None:
    for figures in result["phases"].values():
        assert figures["cycles"] > 0 and figures["histogram_periods"] > 0
        # The histogram and the late counter are both the loop's own and count the same periods;
        # /metrics reads them one after the other while the loop runs, so a late period landing
        # between the two reads can be in one and not yet the other, at each of the two snapshots.
        assert abs(figures["periods_over_1_5ms"] - figures["late_periods"]) <= 2
        assert figures["state_samples"] > 0
        assert figures["moves_queued"] > 0
    assert isinstance(result["realtime"], bool)


def test_the_clients_made_requests_and_received_telemetry(result: dict[str, Any]) -> None:
    unloaded, loaded = result["phases"]["unloaded"], result["phases"]["loaded"]
    assert unloaded["state_requests"] > 0
    assert loaded["state_requests"] > 0 and loaded["requests_completed"] > 0
    # The load client spreads its requests over all six endpoints.
    assert len(loaded["requests"]) == 6 and all(n > 0 for n in loaded["requests"].values())
    assert loaded["ws_clients"] == 1 and loaded["ws_messages"] > 0
    assert all(rate > 0 for rate in loaded["ws_messages_per_s_per_client"])
    assert unloaded["ws_messages"] == 0  # the WebSocket clients only run in the loaded phase
    # The lean client re-sends on a kept-alive connection the server closed; it never misreads one.
    assert not any("ProbeError" in cause for cause in loaded["failures"]), loaded["failures"]


def test_the_bare_loop_probe_ran_in_the_same_run_and_sits_beside_the_loop(result: dict[str, Any]) -> None:
    probe = result["probe"]
    assert probe["periods"] == probe["before"]["periods"] + probe["after"]["periods"] > 0
    assert probe["period_s"] * 1e6 == result["sample_period_us"]
    assert 0 <= probe["p50_jitter_us"] <= probe["p99_jitter_us"] <= probe["p999_jitter_us"] <= probe["max_jitter_us"]
    assert isinstance(probe["realtime"], bool)
    for name, figures in result["phases"].items():
        assert figures["probe_late_share"] == probe["late_share"]
        assert figures["loop_late_share"] == figures["late_periods"] / figures["cycles"]
        expected = figures["loop_late_share"] <= probe["late_share"] + result["targets"]["late_share_over_probe"]
        assert result["verdicts"][name]["loop_late_share_over_probe"] is expected
    text = format_service_bench(result)
    assert "bare-loop probe (the loop's timing, no work" in text and "late periods over the probe's" in text


def test_the_table_shows_both_phases_and_the_verdicts(result: dict[str, Any]) -> None:
    text = format_service_bench(result)
    assert "unloaded" in text and "loaded" in text
    assert "p99 |period - 1 ms|" in text and "GET /api/state p99" in text and "periods > 1.5 ms" in text
    assert "pass" in text or "FAIL" in text
    assert "real-time priority" in text


def test_histogram_figures_bound_the_jitter_at_bucket_resolution() -> None:
    # 50 µs buckets up to 2 ms, then +Inf: 990 periods in 950-1050 µs, 9 in 1100-1150 µs, 1 above 2 ms.
    edges = [(b + 1) * 50e-6 for b in range(40)] + [math.inf]
    counts = [0] * len(edges)
    counts[19], counts[20], counts[22], counts[-1] = 500, 490, 9, 1
    figures = histogram_figures(edges, counts, 1e-3)
    assert figures["periods"] == 1000
    assert figures["p99_abs_dev_us_bound"] == pytest.approx(50.0)  # 99.0 % lie within ±50 µs
    assert figures["late"] == 1 and figures["late_share"] == pytest.approx(1e-3)
    counts[19] -= 1
    counts[-1] += 1  # now under 99 % within ±50 µs: the next-farthest bucket sets the bound
    assert histogram_figures(edges, counts, 1e-3)["p99_abs_dev_us_bound"] == pytest.approx(150.0)


def test_bad_arguments_are_refused_before_a_server_starts(reference_path: Path) -> None:
    with pytest.raises(ParameterError, match="seconds"):
        run_service_bench(reference_path, seconds=0.0)
    with pytest.raises(ParameterError, match="ws_rate_hz"):
        run_service_bench(reference_path, seconds=1.0, ws_rate_hz=500.0)


def test_the_verdicts_follow_the_measured_figures(result: dict[str, Any]) -> None:
    for name, ph in result["phases"].items():
        v = result["verdicts"][name]
        assert v["requests_failed"] is (ph["requests_failed"] == 0)
        assert v["requests_dropped"] is (ph["requests_dropped"] == 0)
        assert v["achieved_rps"] is (ph["achieved_rps"] >= TARGET_ACHIEVED_SHARE * ph["target_rps"])
        assert v["moves_refused"] is (ph["moves_queued"] > 0 and ph["moves_refused"] == 0)
        assert missing_figures(ph) == [] and v["data_complete"]  # every figure was measured (as above)
    loaded = result["phases"]["loaded"]
    floor_hz = TARGET_ACHIEVED_SHARE * loaded["ws_target_hz"]
    assert result["verdicts"]["loaded"]["ws_messages_per_s_per_client"] is all(
        r >= floor_hz for r in loaded["ws_messages_per_s_per_client"]
    )
    # The worst of the other endpoints: each one's own p99, /api/state judged on its own.
    others = {path: lat["p99"] for path, lat in loaded["latency_ms"].items() if path != "/api/state"}
    assert loaded["other_p99_ms_max"] == max(others.values())
    assert loaded["other_p99_worst_path"] in others
    assert result["verdicts"]["loaded"]["other_p99_ms_max"] is (max(others.values()) <= TARGET_OTHER_P99_MS)
    assert result["frame_failures"] == 0  # no console frame raised (the console is on in the reference config)
    assert result["passed"] is (
        all(all(v.values()) for v in result["verdicts"].values()) and not result["frame_failures"]
    )
    assert result["targets"]["achieved_share_of_offered"] == TARGET_ACHIEVED_SHARE


def _served_in_full(measured: dict[str, Any]) -> dict[str, Any]:
    """The measured loaded phase with its load figures set to what was offered, and the period
    deviation and the latencies to half their targets (this host's own stalls can push the
    measured ones past them, and then flipping one to infinity or nan changes no verdict); the
    other timings kept."""
    phase = copy.deepcopy(measured)
    phase.update(
        p99_abs_period_dev_us_bound=TARGET_JITTER_US / 2,
        state_p99_ms=TARGET_STATE_P99_MS / 2,
        other_p99_ms_max=TARGET_OTHER_P99_MS / 2,
        requests_failed=0,
        requests_dropped=0,
        achieved_rps=phase["target_rps"],
        ws_errors=0,
        moves_refused=0,
        ws_messages_per_s_per_client=[phase["ws_target_hz"]] * phase["ws_clients"],
    )
    return phase


@pytest.mark.parametrize(
    ("change", "fails"),
    [
        ({"requests_dropped": 1}, {"requests_dropped"}),
        ({"requests_failed": 3}, {"requests_failed"}),
        ({"achieved_rps": "0.94 offered"}, {"achieved_rps"}),
        ({"ws_messages_per_s_per_client": "0.94 subscribed"}, {"ws_messages_per_s_per_client"}),
        ({"ws_messages_per_s_per_client": []}, {"ws_messages_per_s_per_client", "data_complete"}),
        ({"ws_errors": 1}, {"ws_errors"}),
        ({"moves_refused": 1}, {"moves_refused"}),
        ({"moves_queued": 0}, {"moves_refused"}),
        ({"state_p99_ms": math.nan}, {"state_p99_ms", "data_complete"}),
        ({"achieved_rps": math.nan}, {"achieved_rps", "data_complete"}),
        ({"other_p99_ms_max": math.nan}, {"other_p99_ms_max", "data_complete"}),
        ({"other_p99_ms_max": "just over its target"}, {"other_p99_ms_max"}),
        ({"histogram_periods": 0}, {"data_complete"}),
        ({"state_samples": 0}, {"data_complete"}),
        ({"p99_abs_period_dev_us_bound": math.inf}, {"p99_abs_period_dev_us_bound"}),  # measured: off the scale
    ],
)
def test_a_shortfall_or_a_gap_fails_its_verdict(
    result: dict[str, Any], change: dict[str, Any], fails: set[str]
) -> None:
    full = _served_in_full(result["phases"]["loaded"])
    before = phase_verdicts(full)
    assert all(before[key] for key in LOAD_VERDICTS | WS_VERDICTS | OTHER_VERDICTS), before
    phase = copy.deepcopy(full)
    for key, value in change.items():
        if value == "0.94 offered":
            value = 0.94 * phase["target_rps"]
        elif value == "just over its target":
            value = TARGET_OTHER_P99_MS * 1.001
        elif value == "0.94 subscribed":
            value = [0.94 * phase["ws_target_hz"]] * phase["ws_clients"]
        phase[key] = value
    after = phase_verdicts(phase)
    assert {key for key in after if before[key] and not after[key]} == fails


def test_the_offered_share_is_the_boundary(result: dict[str, Any]) -> None:
    phase = _served_in_full(result["phases"]["loaded"])
    phase["achieved_rps"] = TARGET_ACHIEVED_SHARE * phase["target_rps"]
    phase["ws_messages_per_s_per_client"] = [TARGET_ACHIEVED_SHARE * phase["ws_target_hz"]] * phase["ws_clients"]
    v = phase_verdicts(phase)
    assert v["achieved_rps"] and v["ws_messages_per_s_per_client"]
    phase["achieved_rps"] *= 0.999
    assert not phase_verdicts(phase)["achieved_rps"]


def test_the_table_names_a_failed_load_verdict(result: dict[str, Any]) -> None:
    changed = copy.deepcopy(result)
    changed["phases"]["loaded"]["requests_dropped"] = 5
    changed["verdicts"]["loaded"] = phase_verdicts(changed["phases"]["loaded"])
    verdict_line = next(
        line for line in format_service_bench(changed).splitlines() if line.startswith(("FAILED:", "all targets met"))
    )
    assert verdict_line.startswith("FAILED:") and "requests dropped (over 64 in flight) (loaded)" in verdict_line
