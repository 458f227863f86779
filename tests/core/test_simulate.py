"""The closed loop: determinism, the Lyapunov function, error-mode decay rates."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from arcsync_core.controllers import AdaptiveController, Measurement, Reference
from arcsync_core.estimators import ESTIMATORS, VelocityEstimator
from arcsync_core.plant import PlantParams, PlantState, PlantTruth
from arcsync_core.simulate import Scenario, simulate
from arcsync_core.trajectory import plan_move
from server.config.building import build

# A continuous, friction-free, unquantised plant for the analytic checks.
SMOOTH = PlantParams(
    [0.0025, 0.003, 0.002],
    [0.05, 0.06, 0.04],
    coulomb_range_v=(0.0, 0.0),
    static_ratio=1.0,
    encoder_mm_per_count=0.0,
    dac_bits=0,
    substeps=1,
    command_limit_v=1e9,
)
TRUTH = PlantTruth(
    np.array([[0.003, 0.0028, 0.0017]]), np.array([[0.06, 0.05, 0.045]]), np.zeros((1, 3)), np.zeros((1, 3))
)


def test_same_seed_same_numbers_other_seed_other_draws(reference_path) -> None:
    _, scenario, ctrls = build(reference_path)
    a = simulate(scenario, ctrls["arc"], 4, 11)
    b = simulate(scenario, ctrls["arc"], 4, 11)
    c = simulate(scenario, ctrls["arc"], 4, 12)
    assert np.array_equal(a.traces.command_v, b.traces.command_v)
    assert a.metrics.summary() == b.metrics.summary()
    assert not np.array_equal(a.truth.theta1_v_s2_mm, c.truth.theta1_v_s2_mm)
    assert not np.array_equal(a.traces.command_v, c.traces.command_v)


def test_ac_lyapunov_function_never_increases() -> None:
    _, _, ctrls = build("configs/reference.yaml")
    ac = ctrls["ac"]
    assert isinstance(ac, AdaptiveController)
    ac = dataclasses.replace(ac, command_limit_v=1e9)
    dt = 2e-5
    move = plan_move([0, 0, 0], [5, 5, 5], "cycloidal", duration_s=0.2)
    scenario = Scenario(SMOOTH, move, dt, 0.25)
    result = simulate(scenario, ac, 1, 0, truth=TRUTH, true_velocity=True, record_trials=1)
    tr = result.traces
    assert tr.estimates is not None
    # V = Σ_i ½ θ1_i Z_i² + Σ_ij θ̃_ij² / (2 γ_ij), with the true velocity the loop used.
    x = tr.true_position_mm[0]
    v = tr.velocity_estimate_mm_s[0]
    z, _ = ac.sliding(Measurement(x, v), Reference(tr.desired_mm, *move.sample(tr.time_s)[1:]))
    theta = np.stack([TRUTH.theta1_v_s2_mm[0], TRUTH.theta2_v_s_mm[0], np.zeros(3)], axis=-1)
    # The estimate recorded at sample k is the one after that sample's update: pair it with k+1.
    tilde = theta - tr.estimates[0][:-1]
    lyap = 0.5 * np.sum(theta[:, 0] * z[1:] ** 2, axis=-1) + np.sum(tilde**2 / (2 * ac.gamma), axis=(-1, -2))
    rises = np.diff(lyap)
    assert lyap[-1] < 0.9 * lyap[0]
    assert np.max(rises) <= 1e-6 * lyap[0], f"V rose by {np.max(rises):.3g} (V0 = {lyap[0]:.3g})"


def test_with_z_zero_sync_modes_decay_at_kp_plus_ks_and_common_mode_at_kp() -> None:
    kp, ks = 20.0, 15.0
    theta = np.stack([TRUTH.theta1_v_s2_mm[0], TRUTH.theta2_v_s_mm[0], np.zeros(3)], axis=-1)
    exact = AdaptiveController(
        [kp] * 3,
        [ks] * 3,
        [0.5] * 3,
        np.zeros((3, 3)),
        theta * 0.5 - [0, 0, 1],
        theta * 2 + [0, 0, 1],
        theta,
        np.ones((3, 3)),
        robust=False,
        projection=False,
        command_limit_v=1e9,
        kind="ac",
    )
    hold = plan_move([0, 0, 0], [0, 0, 0], duration_s=1.0)
    x0 = np.array([0.3, -0.1, 0.1])
    e0 = -x0
    es0 = x0.mean() - x0
    v0 = kp * e0 + ks * es0  # ė = -v, so Z(0) = -v0 + kp e0 + ks es0 = 0
    start = PlantState(x0[None, :].copy(), v0[None, :].copy())
    scenario = Scenario(SMOOTH, hold, 1e-5, 0.15)
    result = simulate(scenario, exact, 1, 0, truth=TRUTH, initial_state=start, true_velocity=True)
    e = -result.traces.true_position_mm[0]
    t = result.traces.time_s
    common = e.mean(axis=1)
    diff = e[:, 0] - e[:, 1]
    rate_common = -np.polyfit(t, np.log(np.abs(common)), 1)[0]
    rate_diff = -np.polyfit(t, np.log(np.abs(diff)), 1)[0]
    assert rate_common == pytest.approx(kp, rel=0.01)
    assert rate_diff == pytest.approx(kp + ks, rel=0.01)


@pytest.mark.parametrize("kind", ESTIMATORS)
def test_velocity_estimators_follow_a_ramp(kind: str) -> None:
    est = VelocityEstimator(kind)  # type: ignore[arg-type]
    q = 0.01534
    state = est.init(np.zeros((1, 3)))
    v_true = np.array([[30.0, -12.0, 5.0]])
    got = []
    for k in range(1, 400):
        x = np.floor(v_true * k * 1e-3 / q) * q
        v, state = est.step(state, x, 1e-3, 0.0)
        got.append(v)
    mean_v = np.mean(got[200:], axis=0)
    assert np.allclose(mean_v, v_true, atol=0.5)
    if kind != "backward":
        # The better estimators are much quieter than the backward difference's ±15 mm/s steps.
        assert np.max(np.std(got[200:], axis=0)) < 5.0
