"""Behaviour of the core benchmark: it runs, every figure is sane, and its reference tracks.

No timing is asserted: the machine is shared, so only the shape and consistency of the
figures are checked, never whether a target was met.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import fields

import numpy as np
import pytest

from arcsync_core.controllers import AdaptiveController
from arcsync_core.errors import ParameterError
from arcsync_core.estimators import VelocityEstimator
from arcsync_core.plant import PlantParams, PlantTruth
from arcsync_core.simulate import Scenario, simulate
from arcsync_core.trajectory import plan_move
from server.bench.core import (
    REFERENCE_MAX_FINAL_ERROR_MM,
    CoreBenchResult,
    checks,
    format_core_bench,
    python_control_reference,
    run_core_bench,
    same_loop_deviation,
)

LOAD = np.array([1.0, 1.25, 0.8])
THETA1 = 0.0025 * LOAD  # V·s²/mm
THETA2 = 0.05 * LOAD  # V·s/mm


def _scenario() -> Scenario:
    """The reference scenario: cycloidal 30 mm in 1 s on every axis, watched for 1.6 s at 1 kHz."""
    plant = PlantParams(THETA1, THETA2)
    move = plan_move([0, 0, 0], [30, 30, 30], "cycloidal", duration_s=1.0)
    return Scenario(plant, move, 1e-3, 1.6, VelocityEstimator("observer", cutoff_hz=150.0, bandwidth_hz=60.0))


def _arc() -> AdaptiveController:
    """ARC with the reference gains and a box of 0.4…2.5 × nominal (d within ±1 V)."""
    nominal = np.stack([THETA1, THETA2, np.zeros(3)], -1)
    lower = np.stack([0.4 * THETA1, 0.4 * THETA2, -np.ones(3)], -1)
    upper = np.stack([2.5 * THETA1, 2.5 * THETA2, np.ones(3)], -1)
    return AdaptiveController(
        np.array([40.0, 35.0, 35.0]),
        np.array([30.0, 25.0, 25.0]),
        np.full(3, 0.3),
        np.broadcast_to((2e-5, 2e-4, 1.0), (3, 3)),
        lower,
        upper,
        nominal,
        np.broadcast_to((1.0, 40.0, 4.0), (3, 3)),
        robust=True,
        projection=True,
        kind="arc",
    )


@pytest.fixture(scope="module")
def result() -> CoreBenchResult:
    # Small counts: this checks behaviour, and must stay well under the suite's time budget.
    return run_core_bench(_scenario(), _arc(), n_trials=20, seed=0, reference_trials=1, step_repetitions=2000)


def test_every_figure_is_finite_and_positive(result: CoreBenchResult) -> None:
    for f in fields(result):
        value = getattr(result, f.name)
        if f.name in ("failed", "step_timed_realtime"):
            continue
        assert math.isfinite(value), f"{f.name} = {value}"
        if f.name not in ("python_control_final_error_mm", "reference_deviation_mm"):
            assert value > 0, f"{f.name} = {value}"
    assert result.n_trials == 20


def test_python_control_reference_tracked(result: CoreBenchResult) -> None:
    assert 0 <= result.python_control_final_error_mm < REFERENCE_MAX_FINAL_ERROR_MM


def test_figures_are_consistent(result: CoreBenchResult) -> None:
    r = result
    assert r.batch_per_trial_ms == pytest.approx(1e3 * r.batch_wall_s / r.n_trials)
    assert r.speedup_vs_python_control == pytest.approx(r.python_control_per_trial_ms / r.batch_per_trial_ms)
    assert r.step_us_p50 <= r.step_us_p99
    assert r.step_share_of_period == pytest.approx(r.step_us_p50 / (r.sample_period_s * 1e6))
    assert r.batch_realtime_factor_per_trial == pytest.approx(r.n_trials * r.observe_s / r.batch_wall_s)
    assert r.parallel_speedup == pytest.approx(r.batch_one_core_wall_s / r.batch_wall_s)
    assert r.single_trial_speedup_vs_python_control == pytest.approx(r.python_control_per_trial_ms / r.single_trial_ms)
    assert r.plant_step_us_p50 <= r.plant_step_us_p99
    assert r.hal_read_us_p50 <= r.hal_read_us_p99
    assert r.step_p99_share_of_period == pytest.approx(r.step_us_p99 / (r.sample_period_s * 1e6))
    # The verdict lists exactly the checks that failed.
    assert set(r.failed) == {name for name, ok in checks(r) if not ok}


def test_the_reference_solves_the_same_loop(result: CoreBenchResult) -> None:
    """Without quantisation, friction and the estimator, python-control's continuous loop and
    the kernel's sampled one agree to the stated tolerance (physics, not speed)."""
    assert result.reference_deviation_mm <= result.reference_tolerance_mm


def test_the_same_loop_check_can_fail() -> None:
    """A different controller in the batch than in the reference shows up as a deviation."""
    scenario, arc = _scenario(), _arc()
    truth = simulate(scenario, arc, 1, 0).truth
    ok = same_loop_deviation(scenario, arc, truth)
    softer = dataclasses.replace(arc, k_v_s_mm=np.full(3, 0.03))
    plain = dataclasses.replace(scenario.plant, encoder_mm_per_count=0.0, dac_bits=0)
    zeros = np.zeros((1, 3))
    batch = simulate(
        dataclasses.replace(scenario, plant=plain),
        softer,
        1,
        0,
        truth=PlantTruth(truth.theta1_v_s2_mm, truth.theta2_v_s_mm, zeros, zeros),
        true_velocity=True,
        record_trials=1,
    )
    _, _, reference = python_control_reference(
        dataclasses.replace(scenario, plant=plain),
        arc,
        PlantTruth(truth.theta1_v_s2_mm, truth.theta2_v_s_mm, zeros, zeros),
        trajectory=True,
    )
    k = batch.traces.true_position_mm.shape[1]
    mismatch = float(np.max(np.abs(reference[:k] - batch.traces.true_position_mm[0])))
    assert mismatch > 10 * ok


def test_reference_and_batch_trial_0_both_reach_the_target() -> None:
    """The python-control loop on batch trial 0's plant, and that trial itself, both end on target."""
    scenario, arc = _scenario(), _arc()
    batch = simulate(scenario, arc, 5, 0)
    _, final_error_mm = python_control_reference(scenario, arc, batch.truth.trial(0))
    batch_final_mm = float(np.max(batch.metrics.final_tracking_error_mm[0]))
    assert final_error_mm < REFERENCE_MAX_FINAL_ERROR_MM
    assert batch_final_mm < REFERENCE_MAX_FINAL_ERROR_MM


def test_format_marks_each_target(result: CoreBenchResult) -> None:
    text = format_core_bench(result)
    for label in ("speed-up vs python-control", "p50 share", "p99 share", "real-time factor, batch", "same loop"):
        line = next(row for row in text.splitlines() if label in row)
        assert line.rstrip().endswith(("pass", "FAIL")), line


@pytest.mark.parametrize("field", ["n_trials", "reference_trials", "batch_repeats"])
def test_counts_below_one_are_refused_by_name(field: str) -> None:
    with pytest.raises(ParameterError, match=f"{field}: 0 must be >= 1"):
        run_core_bench(_scenario(), _arc(), **{field: 0})  # type: ignore[arg-type]
