"""The kernel's own exp (the Stribeck term's): libm's numbers to 1 ulp over its domain, exp(0)
exactly 1, NaN kept, and the clamp below LOWEST an absolute difference under 1e-307."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arcsync_core.kernel.exp_kernel import LOWEST, exp_nonpositive


def test_within_one_ulp_of_libm() -> None:
    rng = np.random.default_rng(13)
    xs = np.concatenate(
        [-rng.uniform(0.0, -LOWEST, 20000), -rng.uniform(0.0, 20.0, 20000), -rng.uniform(0.0, 1e-6, 2000)]
    )
    for x in xs:
        got, want = exp_nonpositive(float(x)), math.exp(float(x))
        assert abs(got - want) <= np.spacing(want), (x, got, want)


@pytest.mark.parametrize("x", [0.0, -0.0])
def test_exp_of_zero_is_exactly_one(x: float) -> None:
    # friction_substep relies on it: at rest, static friction is fc + (fs - fc) * exp(0).
    assert exp_nonpositive(x) == 1.0


def test_nan_stays_nan() -> None:
    assert math.isnan(exp_nonpositive(math.nan))


@pytest.mark.parametrize("x", [LOWEST - 0.5, -745.0, -1e6, -math.inf])
def test_below_lowest_is_clamped_to_a_negligible_value(x: float) -> None:
    got = exp_nonpositive(x)
    assert got == exp_nonpositive(LOWEST)
    assert abs(got - math.exp(x)) < 1e-307
