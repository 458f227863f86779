"""Trajectories: endpoints, synchronised start and finish, limits, sequences."""

from __future__ import annotations

import numpy as np
import pytest

from arcsync_core.errors import ParameterError
from arcsync_core.trajectory import PROFILES, MoveSequence, back_and_forth, plan_move, plan_stop

START = np.array([0.0, 5.0, -2.0])
TARGET = np.array([30.0, 10.0, -12.0])


@pytest.mark.parametrize("profile", PROFILES)
def test_all_axes_start_and_finish_together(profile: str) -> None:
    move = plan_move(START, TARGET, profile, duration_s=0.8, t0_s=0.1)  # type: ignore[arg-type]
    t = np.linspace(0.0, 1.2, 2401)
    x, v, a = move.sample(t)
    assert np.allclose(x[t <= 0.1], START) and np.allclose(x[t >= 0.9], TARGET, atol=1e-9)
    assert np.allclose(v[0], 0.0) and np.allclose(v[-1], 0.0)
    # The same normalised progress on every axis: fractions of the way are equal.
    frac = (x - START) / (TARGET - START)
    assert np.allclose(frac, frac[:, :1], atol=1e-9)
    # Velocity is the derivative of position, acceleration of velocity.
    dt = t[1] - t[0]
    assert np.allclose(np.gradient(x, dt, axis=0)[5:-5], v[5:-5], atol=1e-2 * np.max(np.abs(v)))
    if profile != "trapezoidal":  # the trapezoid's acceleration jumps
        assert np.allclose(np.gradient(v, dt, axis=0)[5:-5], a[5:-5], atol=2e-2 * np.max(np.abs(a)))


def test_cycloid_matches_the_paper_peaks() -> None:
    move = plan_move([0, 0, 0], [30, 30, 30], "cycloidal", duration_s=1.0)
    v_peak, a_peak, _ = move.peaks()
    assert v_peak == pytest.approx([60.0] * 3)
    assert a_peak == pytest.approx([2 * np.pi * 30] * 3)  # 188 mm/s²
    x, _, _ = move.sample(0.5)
    assert x == pytest.approx([15.0] * 3)


@pytest.mark.parametrize("profile", PROFILES)
def test_limits_are_respected_and_one_axis_reaches_them(profile: str) -> None:
    move = plan_move(
        START,
        TARGET,
        profile,
        max_velocity_mm_s=40.0,
        max_acceleration_mm_s2=150.0,  # type: ignore[arg-type]
        max_jerk_mm_s3=3000.0,
    )
    t = np.linspace(0, move.duration_s, 20001)
    _, v, a = move.sample(t)
    assert np.max(np.abs(v)) <= 40.0 * (1 + 1e-6)
    assert np.max(np.abs(a)) <= 150.0 * (1 + 1e-3)
    # Shortest: the leading axis touches a limit.
    assert max(np.max(np.abs(v)) / 40.0, np.max(np.abs(a)) / 150.0) > 0.98


def test_sequences_run_back_to_back() -> None:
    seq = back_and_forth(30.0, 1.0, 0.5, 2)
    assert seq.end_s == pytest.approx(5.5)
    x, _, _ = seq.sample(np.array([1.2, 2.7, 4.2, 5.6]))
    assert np.allclose(x[:, 0], [30.0, 0.0, 30.0, 0.0])
    with pytest.raises(ParameterError, match=r"moves\[1\]"):
        MoveSequence(
            (plan_move([0, 0, 0], [1, 1, 1], duration_s=1.0), plan_move([1, 1, 1], [0, 0, 0], duration_s=1.0, t0_s=0.5))
        )


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"duration_s": 0.0}, "duration_s"),
        ({"duration_s": float("nan")}, "duration_s"),
        ({"duration_s": -1.0}, "duration_s"),
        ({"max_velocity_mm_s": 10.0}, "duration_s"),
        ({"max_velocity_mm_s": -1.0, "max_acceleration_mm_s2": 5.0}, "max_velocity_mm_s"),
    ],
)
def test_bad_moves_name_the_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ParameterError, match=field):
        plan_move(START, TARGET, "cycloidal", **kwargs)  # type: ignore[arg-type]


def test_bad_targets_are_refused() -> None:
    with pytest.raises(ParameterError, match="targets_mm"):
        plan_move(START, [1.0, 2.0], duration_s=1.0)
    with pytest.raises(ParameterError, match="targets_mm"):
        plan_move(START, [1.0, float("inf"), 2.0], duration_s=1.0)


@pytest.mark.parametrize("profile", PROFILES)
def test_scalar_sampling_equals_the_array_path(profile: str) -> None:
    # The live loop samples one instant at a time through a scalar fast path; it must give the
    # very numbers of the vectorised path the batch simulation uses, before, during and after.
    move = plan_move([0.0, 5.0, -2.0], [30.0, 10.0, 4.0], profile, duration_s=1.2, t0_s=0.3)  # type: ignore[arg-type]
    times = np.array([0.0, 0.3, 0.31, 0.5, 0.9, 1.2, 1.4999, 1.5, 2.0])
    xs, vs, accs = move.sample(times)
    for k, t in enumerate(times):
        x, v, a = move.sample(float(t))
        assert x.shape == (3,)
        np.testing.assert_allclose(x, xs[k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(v, vs[k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a, accs[k], rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("velocity_mm_s", [[60.0, -30.0, 5.0], [0.0, 0.0, 0.0], [1e-3, 0.0, -250.0]])
def test_a_stop_ramp_sampled_at_one_instant_is_its_array_path_exactly(velocity_mm_s: list[float]) -> None:
    # The live loop brakes on a compiled one-instant path: the same operations, so the very numbers.
    ramp = plan_stop([1.0, -2.0, 30.0], velocity_mm_s, [200.0, 150.0, 300.0], 0.7)
    times = np.array([0.0, 0.7, 0.7001, 0.75, ramp.end_s - 1e-9, ramp.end_s, ramp.end_s + 0.1])
    xs, vs, accs = ramp.sample(times)
    for k, t in enumerate(times):
        x, v, a = ramp.sample(float(t))
        assert x.shape == v.shape == a.shape == (3,)
        assert np.array_equal(x, xs[k]) and np.array_equal(v, vs[k]) and np.array_equal(a, accs[k])
