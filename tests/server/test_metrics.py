"""``/metrics`` in-process: the collector's text, read back by the bench's parser.

A stand-in for the service (a status block of its own, the last ring row and loop figures) is
enough: the collector reads nothing else.  The families, their types and HELP texts and the
bucket edges are the ones ``/metrics`` has always had; the counts round-trip exactly.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

from server.api.prometheus import exposition, metrics_registry
from server.bench.service import ServiceBenchError, parse_counter, parse_histogram
from server.loop.shared import COMPUTE_BIN_US, COMPUTE_BINS, HIST_BINS, StatusBlock
from server.machine.trace import COL, STATE_CODES, TRACE_COLUMNS, MachineState

FAMILIES = {
    "arcsync_loop_cycles": ("counter", "Control periods run."),
    "arcsync_loop_late_periods": ("counter", "Periods longer than 1.5 sample periods."),
    "arcsync_loop_p99_period_seconds": ("gauge", "p99 period over the last 5 s."),
    "arcsync_loop_period_seconds": ("histogram", "Loop period histogram."),
    "arcsync_loop_compute_seconds": (
        "histogram",
        "Controller compute per cycle: velocity estimate and controller step.",
    ),
    "arcsync_loop_busy_seconds": ("histogram", "Loop work per cycle apart from the time inside the HAL."),
    "arcsync_state": ("gauge", "Machine state (1 for the current one)."),
}


class _Ring:
    def __init__(self, rows: np.ndarray) -> None:
        self.rows = rows

    def latest(self, n: int) -> np.ndarray:
        return self.rows[-n:]


class _Loop:
    def __init__(self, status: StatusBlock, rows: np.ndarray) -> None:
        self.status = status
        self.ring = _Ring(rows)


class _Service:
    """What the collector reads of :class:`server.service.service.Service`."""

    def __init__(self, status: StatusBlock, rows: np.ndarray) -> None:
        self.loop = _Loop(status, rows)

    def loop_stats(self) -> dict[str, Any]:
        return {"p99_period_us": 1003.0720000001}


@pytest.fixture
def status() -> Iterator[StatusBlock]:
    block = StatusBlock()
    yield block
    block.close()


def _service(status: StatusBlock, rows: int = 1) -> _Service:
    rng = np.random.default_rng(0)
    status.period_histogram[:] = rng.integers(0, 50, HIST_BINS)
    status.compute_histogram[:] = rng.integers(0, 50, COMPUTE_BINS)
    status.busy_histogram[:] = rng.integers(0, 50, COMPUTE_BINS)
    status.cycles, status.late_periods = 123_456, 7
    trace = np.zeros((rows, len(TRACE_COLUMNS)))
    if rows:
        trace[-1, COL["state"]] = STATE_CODES[MachineState.ENABLED]
    return _Service(status, trace)


def test_the_families_are_named_typed_and_described_as_before(status: StatusBlock) -> None:
    svc = _service(status)
    families = {f.name: f for f in text_string_to_metric_families(exposition(metrics_registry(svc)))}
    assert {name: (f.type, f.documentation) for name, f in families.items()} == FAMILIES
    states = {s.labels["state"]: s.value for s in families["arcsync_state"].samples}
    assert states == {"disabled": 0, "enabled": 1, "moving": 0, "fault": 0, "estop": 0}
    assert families["arcsync_loop_p99_period_seconds"].samples[0].value == 0.001003072  # to the nanosecond


def test_the_bench_reads_back_every_count(status: StatusBlock) -> None:
    svc = _service(status)
    text = exposition(metrics_registry(svc))
    assert '_bucket{le="0.000050"}' in text and '_bucket{le="+Inf"}' in text  # the edges' labels as before
    assert "_sum" not in text  # the loop keeps no sum
    for name, counts, bins, bin_s in (
        ("arcsync_loop_period_seconds", status.period_histogram, HIST_BINS, 50e-6),
        ("arcsync_loop_compute_seconds", status.compute_histogram, COMPUTE_BINS, COMPUTE_BIN_US * 1e-6),
        ("arcsync_loop_busy_seconds", status.busy_histogram, COMPUTE_BINS, COMPUTE_BIN_US * 1e-6),
    ):
        edges, cumulative = parse_histogram(text, name)
        assert edges[:-1] == pytest.approx([(b + 1) * bin_s for b in range(bins - 1)]) and math.isinf(edges[-1])
        assert cumulative == np.cumsum(counts).astype(int).tolist()
        assert f"{name}_count {float(cumulative[-1])}" in text
    assert parse_counter(text, "arcsync_loop_cycles_total") == 123_456
    assert parse_counter(text, "arcsync_loop_late_periods_total") == 7


def test_no_state_before_the_first_row_and_a_missing_figure_is_refused(status: StatusBlock) -> None:
    svc = _service(status, rows=0)
    text = exposition(metrics_registry(svc))
    assert "arcsync_state" not in text
    with pytest.raises(ServiceBenchError, match="no arcsync_nothing histogram"):
        parse_histogram(text, "arcsync_nothing")
    with pytest.raises(ServiceBenchError, match="no arcsync_nothing_total"):
        parse_counter(text, "arcsync_nothing_total")
