"""Run metrics, accumulated sample by sample so that large batches need no full trace.

Per trial and axis: max |e| and |es| [mm], their RMS, the final errors, peak and RMS command
[V], the fraction of samples whose command saturated, and the range every estimate took.
Overall figures take the max (or RMS) over trials, axes and time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arcsync_core.kernel.live_kernel import add_period_metrics
from arcsync_core.kernel.metrics_kernel import (
    MAX_E,
    MAX_ES,
    N_ROWS,
    PEAK_U,
    SATURATED,
    SUM_E2,
    SUM_ES2,
    SUM_U2,
    add_batch,
    add_estimates_batch,
)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class RunMetrics:
    """Per trial and axis arrays (n, 3), the estimates' ranges (n, 3, 3), and overall figures."""

    max_tracking_error_mm: FloatArray
    max_sync_error_mm: FloatArray
    rms_tracking_error_mm: FloatArray
    rms_sync_error_mm: FloatArray
    final_tracking_error_mm: FloatArray
    final_sync_error_mm: FloatArray
    peak_command_v: FloatArray
    rms_command_v: FloatArray
    saturation_fraction: FloatArray
    estimate_min: FloatArray | None
    estimate_max: FloatArray | None
    estimates_in_bounds: BoolArray | None
    n_samples: int

    @property
    def finite(self) -> bool:
        """No NaN or infinity in any error or command figure."""
        return bool(
            np.all(np.isfinite(self.max_tracking_error_mm))
            and np.all(np.isfinite(self.max_sync_error_mm))
            and np.all(np.isfinite(self.peak_command_v))
        )

    def summary(self) -> dict[str, Any]:
        """The overall figures as plain numbers (mm, V, fractions), plus per-axis maxima."""

        def rms(a: FloatArray) -> float:
            return float(np.sqrt(np.mean(a**2)))

        in_bounds = None if self.estimates_in_bounds is None else bool(np.all(self.estimates_in_bounds))
        return {
            "max_tracking_error_mm": float(np.max(self.max_tracking_error_mm)),
            "max_sync_error_mm": float(np.max(self.max_sync_error_mm)),
            "rms_tracking_error_mm": rms(self.rms_tracking_error_mm),
            "rms_sync_error_mm": rms(self.rms_sync_error_mm),
            "max_final_error_mm": float(np.max(np.abs(self.final_tracking_error_mm))),
            "max_final_sync_error_mm": float(np.max(np.abs(self.final_sync_error_mm))),
            "peak_command_v": float(np.max(self.peak_command_v)),
            "rms_command_v": rms(self.rms_command_v),
            "saturation_fraction": float(np.mean(self.saturation_fraction)),
            "estimates_in_bounds": in_bounds,
            "per_axis": {
                "max_tracking_error_mm": np.max(self.max_tracking_error_mm, axis=0).tolist(),
                "max_sync_error_mm": np.max(self.max_sync_error_mm, axis=0).tolist(),
                "rms_tracking_error_mm": np.sqrt(np.mean(self.rms_tracking_error_mm**2, axis=0)).tolist(),
                "rms_sync_error_mm": np.sqrt(np.mean(self.rms_sync_error_mm**2, axis=0)).tolist(),
                "peak_command_v": np.max(self.peak_command_v, axis=0).tolist(),
                "saturation_fraction": np.mean(self.saturation_fraction, axis=0).tolist(),
            },
        }


_NO_ESTIMATES = np.zeros((1, 3, 3))
"""The estimates of a period without any (:meth:`MetricsAccumulator.add_period` never reads it)."""


class MetricsAccumulator:
    """Accumulates :class:`RunMetrics` one sample at a time for ``n_trials`` trials.

    The sums and extremes live in one (n, 7, 3) array laid out as the compiled kernel's
    (:mod:`arcsync_core.kernel.metrics_kernel`), which does the adding; the compiled closed
    loop fills the same layout and hands it over with :meth:`load`.
    """

    def __init__(self, n_trials: int, box: tuple[FloatArray, FloatArray] | None, command_limit_v: float) -> None:
        # The controllers clip at exactly the limit, so equality marks a saturated sample.
        self._limit_v = command_limit_v
        self._acc = np.zeros((n_trials, N_ROWS, 3))
        self._box = box
        self._est_min: FloatArray | None = None
        self._est_max: FloatArray | None = None
        self._n = 0

    def add(
        self,
        tracking_mm: FloatArray,
        sync_mm: FloatArray,
        drive_v: FloatArray,
        command_v: FloatArray,
        estimates: FloatArray | None,
    ) -> None:
        """One sample: errors, the DAC output, the controller's command, and the estimates, (n, 3)
        each ((n, 3, 3) the estimates)."""
        add_batch(
            self._acc,
            np.asarray(tracking_mm, dtype=np.float64),
            np.asarray(sync_mm, dtype=np.float64),
            np.asarray(drive_v, dtype=np.float64),
            np.asarray(command_v, dtype=np.float64),
            self._limit_v,
        )
        if estimates is not None:
            first = self._est_min is None or self._est_max is None
            if self._est_min is None or self._est_max is None:
                self._est_min = np.empty(estimates.shape)
                self._est_max = np.empty(estimates.shape)
            add_estimates_batch(self._est_min, self._est_max, np.asarray(estimates, dtype=np.float64), first)
        self._n += 1

    def add_period(self, errors_mm: FloatArray, command_v: FloatArray, estimates: FloatArray | None) -> None:
        """:meth:`add` for one trial of the live loop in one compiled call: ``errors_mm`` (2, 1, 3)
        tracking and synchronisation error, ``command_v`` (1, 3) (also the drive), ``estimates``
        (1, 3, 3) or None, each float64, contiguous and writeable as the machine makes them."""
        first = False
        if estimates is None:
            estimates = est_min = est_max = _NO_ESTIMATES
        else:
            first = self._est_min is None or self._est_max is None
            if self._est_min is None or self._est_max is None:
                self._est_min = np.empty(estimates.shape)
                self._est_max = np.empty(estimates.shape)
            est_min, est_max = self._est_min, self._est_max
        add_period_metrics(
            self._acc,
            est_min,
            est_max,
            errors_mm,
            command_v,
            self._limit_v,
            estimates,
            estimates is not _NO_ESTIMATES,
            first,
        )
        self._n += 1

    def load(self, acc: FloatArray, est_min: FloatArray | None, est_max: FloatArray | None, n_samples: int) -> None:
        """Take over sums and extremes the compiled closed loop accumulated: ``acc`` (n, 7, 3),
        the estimate ranges (n, 3, 3) or None, over ``n_samples`` samples."""
        self._acc = acc
        self._est_min, self._est_max = est_min, est_max
        self._n = n_samples

    @property
    def n_samples(self) -> int:
        """How many samples have been added."""
        return self._n

    def finish(self, final_tracking_mm: FloatArray, final_sync_mm: FloatArray) -> RunMetrics:
        n = max(self._n, 1)
        in_bounds = None
        if self._box is not None and self._est_min is not None and self._est_max is not None:
            lo, hi = self._box
            tol = 1e-12
            in_bounds = np.all((self._est_min >= lo - tol) & (self._est_max <= hi + tol), axis=(1, 2))
        acc = self._acc
        return RunMetrics(
            acc[:, MAX_E].copy(),
            acc[:, MAX_ES].copy(),
            np.sqrt(acc[:, SUM_E2] / n),
            np.sqrt(acc[:, SUM_ES2] / n),
            np.abs(final_tracking_mm),
            np.abs(final_sync_mm),
            acc[:, PEAK_U].copy(),
            np.sqrt(acc[:, SUM_U2] / n),
            acc[:, SATURATED] / n,
            self._est_min,
            self._est_max,
            in_bounds,
            self._n,
        )
