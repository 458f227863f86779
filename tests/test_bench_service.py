"""Behaviour of the service benchmark: it starts the real server, loads it, and reports every figure.

No timing is asserted: the machine is shared, so only the shape of the result is checked (every
figure present and finite, the clients did make requests and receive telemetry), never whether a
target was met.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from arcsync_core.errors import ParameterError
from server.bench_service import format_service_bench, histogram_figures, run_service_bench

PHASE_NUMBERS = (
    "duration_s", "cycles", "loop_rate_hz", "histogram_periods", "p99_abs_period_dev_us_bound", "periods_over_1_5ms",
    "share_over_1_5ms", "late_periods", "overruns", "sampled_p99_jitter_us_max", "sampled_p99_compute_us_max",
    "p99_compute_us_bound", "p99_busy_us_bound", "sampled_p99_hal_us_max",
    "state_samples", "state_requests", "state_p50_ms", "state_p99_ms", "state_max_ms", "requests_completed",
    "requests_failed", "requests_dropped", "achieved_rps", "ws_messages", "moves_queued", "moves_refused",
    "client_cpu_share", "server_api_cpu_share", "loop_cpu_share",
)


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
    assert set(result["verdicts"][phase]) == {"p99_abs_period_dev_us_bound", "sampled_p99_jitter_us_max",
                                              "share_over_1_5ms", "p99_compute_us_bound", "state_p99_ms"}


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
