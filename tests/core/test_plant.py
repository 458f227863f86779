"""The plant model: friction with stiction, quantisation, load change, integration accuracy."""

from __future__ import annotations

import numpy as np
import pytest

from arcsync_core.errors import ParameterError
from arcsync_core.plant import (
    LoadChange,
    PlantParams,
    PlantState,
    PlantTruth,
    dac_output,
    draw_plants,
    encoder_read,
    plant_step,
)

PARAMS = PlantParams([0.0025] * 3, [0.05] * 3)


def truth(fc: float = 0.2, ratio: float = 1.4) -> PlantTruth:
    one = np.ones((1, 3))
    return PlantTruth(0.0025 * one, 0.05 * one, fc * one, fc * ratio * one)


def run(u: float, seconds: float, params: PlantParams = PARAMS, t: PlantTruth | None = None) -> PlantState:
    t = t or truth()
    state = PlantState.at_rest(1)
    drive = np.full((1, 3), u)
    for k in range(round(seconds / 1e-3)):
        state = plant_step(params, t, state, drive, k * 1e-3, 1e-3)
    return state


def test_stiction_holds_below_breakaway_and_releases_above() -> None:
    # Coulomb 0.2 V, breakaway 0.28 V: 0.27 V does not move the axis, 0.29 V does.
    assert np.all(run(0.27, 0.2).position_mm == 0.0)
    assert np.all(run(0.29, 0.2).position_mm > 0.0)


def test_steady_velocity_is_drive_less_coulomb_over_theta2() -> None:
    state = run(2.0, 1.0)  # 20 time constants
    assert state.velocity_mm_s == pytest.approx((2.0 - 0.2) / 0.05, rel=1e-6)


def test_exact_and_substep_paths_agree_with_a_fine_reference() -> None:
    # Against 1000 sub-steps per sample: the hybrid exact/sub-step integration is accurate.
    fine = PlantParams([0.0025] * 3, [0.05] * 3, substeps=1000)
    drive = np.array([[1.0, -0.5, 0.35]])
    a, b = PlantState.at_rest(1), PlantState.at_rest(1)
    t = truth()
    for k in range(400):
        u = drive * np.sin(2 * np.pi * 3 * k * 1e-3)  # reversals through zero velocity
        a = plant_step(PARAMS, t, a, u, k * 1e-3, 1e-3)
        b = plant_step(fine, t, b, u, k * 1e-3, 1e-3)
    # Within a twentieth of an encoder count after 400 samples of stick-slip.
    assert np.max(np.abs(a.position_mm - b.position_mm)) < PARAMS.encoder_mm_per_count / 20


def test_a_moving_axis_sticks_when_the_drive_drops_below_breakaway() -> None:
    t = truth()
    state = PlantState(np.zeros((1, 3)), np.full((1, 3), 5.0))
    for k in range(200):
        state = plant_step(PARAMS, t, state, np.full((1, 3), 0.1), k * 1e-3, 1e-3)
    assert np.all(state.velocity_mm_s == 0.0)


def test_dac_saturates_and_quantises() -> None:
    out = dac_output(PARAMS, np.array([[12.0, -30.0, 0.0031]]))
    step = 20.0 / 4096
    assert out[0, 0] == 10.0 and out[0, 1] == -10.0
    assert out[0, 2] == pytest.approx(round(0.0031 / step) * step)


def test_encoder_truncates_to_counts() -> None:
    q = PARAMS.encoder_mm_per_count
    assert q == pytest.approx(0.01534, abs=1e-5)
    read = encoder_read(PARAMS, np.array([[0.0, 1.5 * q, -0.5 * q]]))
    assert np.allclose(read, [[0.0, q, -q]])


def test_load_change_steps_theta1_midway() -> None:
    params = PlantParams([0.0025] * 3, [0.05] * 3, load_changes=(LoadChange(0, 0.05, theta1_scale=1.5),))
    # Same drive, the loaded axis accelerates more slowly after the change.
    state = run(3.0, 0.1, params)
    assert state.position_mm[0, 0] < state.position_mm[0, 1]
    assert state.position_mm[0, 1] == state.position_mm[0, 2]


def test_draws_are_uniform_in_their_ranges_and_seeded() -> None:
    a = draw_plants(PARAMS, 500, np.random.default_rng(3))
    b = draw_plants(PARAMS, 500, np.random.default_rng(3))
    c = draw_plants(PARAMS, 500, np.random.default_rng(4))
    assert np.array_equal(a.theta1_v_s2_mm, b.theta1_v_s2_mm)
    assert not np.array_equal(a.theta1_v_s2_mm, c.theta1_v_s2_mm)
    assert np.all((a.theta1_v_s2_mm >= 0.7 * 0.0025) & (a.theta1_v_s2_mm <= 1.4 * 0.0025))
    assert np.all((a.coulomb_v >= 0.1) & (a.coulomb_v <= 0.4))
    assert np.allclose(a.static_v, 1.4 * a.coulomb_v)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"theta1_nominal_v_s2_mm": [-1.0, 1.0, 1.0]}, "theta1_nominal_v_s2_mm"),
        ({"theta2_nominal_v_s_mm": [float("nan"), 1.0, 1.0]}, "theta2_nominal_v_s_mm"),
        ({"substeps": 0}, "substeps"),
        ({"theta_draw_range": (1.5, 1.0)}, "theta_draw_range"),
    ],
)
def test_bad_plant_parameters_name_the_field(kwargs: dict[str, object], field: str) -> None:
    args: dict[str, object] = {"theta1_nominal_v_s2_mm": [1.0] * 3, "theta2_nominal_v_s_mm": [1.0] * 3}
    args.update(kwargs)
    with pytest.raises(ParameterError, match=field):
        PlantParams(**args)  # type: ignore[arg-type]
