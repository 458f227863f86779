"""The metrics accumulator against numpy's own reductions, NaN and infinity included: a run that
went non-finite must say so in its maxima and estimate ranges, never hide it."""

from __future__ import annotations

import numpy as np
import pytest

from arcsync_core.metrics import MetricsAccumulator


def _samples(rng: np.random.Generator, k: int, n: int) -> np.ndarray:
    return rng.normal(0.0, 1.0, (k, n, 3))


@pytest.mark.parametrize("poison", [None, np.nan, np.inf, -np.inf])
def test_maxima_and_ranges_are_numpys(poison: float | None) -> None:
    rng = np.random.default_rng(7)
    k, n = 50, 4
    tracking, sync, drive = _samples(rng, k, n), _samples(rng, k, n), _samples(rng, k, n)
    estimates = rng.normal(0.0, 1.0, (k, n, 3, 3))
    if poison is not None:
        # Trial 1, axis 2 at sample 20 and one estimate of trial 3 at sample 30; the later samples
        # are finite again, which must not wash the NaN out of a maximum.
        tracking[20, 1, 2] = sync[20, 1, 2] = drive[20, 1, 2] = poison
        estimates[30, 3, 0, 1] = poison
    box = (np.full((3, 3), -10.0), np.full((3, 3), 10.0))
    acc = MetricsAccumulator(n, box, 10.0)
    for j in range(k):
        acc.add(tracking[j], sync[j], drive[j], drive[j], estimates[j])
    m = acc.finish(tracking[-1], sync[-1])
    np.testing.assert_array_equal(m.max_tracking_error_mm, np.max(np.abs(tracking), axis=0))
    np.testing.assert_array_equal(m.max_sync_error_mm, np.max(np.abs(sync), axis=0))
    np.testing.assert_array_equal(m.peak_command_v, np.max(np.abs(drive), axis=0))
    np.testing.assert_array_equal(m.estimate_min, np.min(estimates, axis=0))
    np.testing.assert_array_equal(m.estimate_max, np.max(estimates, axis=0))
    if poison is not None and np.isnan(poison):
        assert np.isnan(m.max_tracking_error_mm[1, 2]) and np.isnan(m.estimate_min[3, 0, 1])
