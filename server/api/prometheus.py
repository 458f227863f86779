"""The loop's figures for Prometheus: a collector read at each scrape, and the app's registry.

:class:`LoopCollector` reads shared memory only (the loop's status block, the last trace row and
the service's cached 5 s window), so a scrape never waits for the loop or the database.  It
yields, in this order:

- ``arcsync_loop_cycles_total``, ``arcsync_loop_late_periods_total`` (counters);
- ``arcsync_loop_p99_period_seconds`` (gauge, p99 period over the last 5 s [s]);
- ``arcsync_loop_period_seconds``, ``arcsync_loop_compute_seconds``, ``arcsync_loop_busy_seconds``
  (histograms of the loop's whole history: cumulative buckets by upper edge [s] and ``_count``;
  there is no ``_sum``, the loop counts bins only);
- ``arcsync_state{state=...}`` (gauge, 1 for the current state), once the ring has a row.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.samples import Sample

from server.loop.shared import COMPUTE_BIN_US, HIST_BIN_US, StatusBlock
from server.service.recorder import state_of
from server.service.service import Service

STATES = ("disabled", "enabled", "moving", "fault", "estop")
"""The machine states ``arcsync_state`` has a series for."""


@dataclass(frozen=True)
class LoopHistogram:
    """One of the loop's histograms in its status block: its bins (``counts`` of the block), each
    ``bin_us`` wide [µs], the last one open (everything longer)."""

    name: str
    help_text: str
    counts: Callable[[StatusBlock], np.ndarray]
    bin_us: float


HISTOGRAMS = (
    LoopHistogram(
        "arcsync_loop_period_seconds", "Loop period histogram.", lambda status: status.period_histogram, HIST_BIN_US
    ),
    LoopHistogram(
        "arcsync_loop_compute_seconds",
        "Controller compute per cycle: velocity estimate and controller step.",
        lambda status: status.compute_histogram,
        COMPUTE_BIN_US,
    ),
    LoopHistogram(
        "arcsync_loop_busy_seconds",
        "Loop work per cycle apart from the time inside the HAL.",
        lambda status: status.busy_histogram,
        COMPUTE_BIN_US,
    ),
)


def histogram_family(spec: LoopHistogram, status: StatusBlock) -> Metric:
    """``spec``'s bins in ``status`` (the loop's status block) as a Prometheus histogram: cumulative
    counts by upper edge (``le`` in seconds, six decimals as the bins are whole microseconds; the
    last ``+Inf``), and ``_count``."""
    counts = spec.counts(status)
    edges = [f"{(b + 1) * spec.bin_us / 1e6:.6f}" for b in range(len(counts) - 1)] + ["+Inf"]
    cumulative = [int(n) for n in np.cumsum(counts)]
    family = HistogramMetricFamily(spec.name, spec.help_text)
    family.add_metric([], list(zip(edges, cumulative, strict=True)), sum_value=None)  # the loop keeps no sum ...
    family.samples.append(Sample(f"{spec.name}_count", {}, cumulative[-1]))  # ... only bins, so the count is exact
    return family


class LoopCollector:
    """A Prometheus collector of one service's loop figures (see the module docstring)."""

    def __init__(self, svc: Service) -> None:
        self.svc = svc

    def collect(self) -> Iterator[Metric]:
        status = self.svc.loop.status
        stats = self.svc.loop_stats()
        yield CounterMetricFamily("arcsync_loop_cycles_total", "Control periods run.", value=int(status.cycles))
        yield CounterMetricFamily(
            "arcsync_loop_late_periods_total", "Periods longer than 1.5 sample periods.", value=int(status.late_periods)
        )
        # Rounded to the nanosecond: the figure is whole nanoseconds at best, and the division's
        # float noise (0.0010030719999999999) would otherwise be printed.
        yield GaugeMetricFamily(
            "arcsync_loop_p99_period_seconds",
            "p99 period over the last 5 s.",
            value=round(stats["p99_period_us"] / 1e6, 9),
        )
        for spec in HISTOGRAMS:
            yield histogram_family(spec, status)
        row = self.svc.loop.ring.latest(1)
        if len(row):
            current = state_of(row[-1])
            state = GaugeMetricFamily("arcsync_state", "Machine state (1 for the current one).", labels=["state"])
            for name in STATES:
                state.add_metric([name], int(name == current))
            yield state


def metrics_registry(svc: Service) -> CollectorRegistry:
    """A registry of its own for one app (not the process-wide default: a test may run several),
    holding :class:`LoopCollector` for ``svc``."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(LoopCollector(svc))
    return registry


def exposition(registry: CollectorRegistry) -> str:
    """The registry's figures now, in Prometheus's text format (0.0.4)."""
    return generate_latest(registry).decode("utf-8")
