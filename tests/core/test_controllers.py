"""Controller laws against hand calculation and against each other (arc-math.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arcsync_core.controllers import (
    AdaptiveController,
    AdaptiveState,
    Measurement,
    PidController,
    Reference,
    project_update,
)
from arcsync_core.gain_ranges import THETA_RANGES
from server.config.building import build

BOX_LO = np.array([[0.001, 0.02, -1.0]] * 3)
BOX_HI = np.array([[0.006, 0.12, 1.0]] * 3)
THETA0 = np.array([[0.0025, 0.05, 0.0], [0.003, 0.06, 0.1], [0.002, 0.04, -0.1]])


def adaptive(**overrides: object) -> AdaptiveController:
    args: dict[str, object] = dict(
        kp_1_s=[40.0, 35.0, 35.0],
        ks_1_s=[30.0, 25.0, 25.0],
        k_v_s_mm=[0.3, 0.4, 0.5],
        gamma=np.full((3, 3), 0.0),
        theta_min=BOX_LO,
        theta_max=BOX_HI,
        theta0=THETA0,
        epsilon=np.array([[2.0, 80.0, 8.0]] * 3),
        robust=False,
        projection=False,
        kind="ac",
    )
    args.update(overrides)
    return AdaptiveController(**args)  # type: ignore[arg-type]


MEAS = Measurement(np.array([[1.00, 1.05, 0.93]]), np.array([[20.0, 21.0, 19.5]]))
REF = Reference(np.array([1.02] * 3), np.array([20.4] * 3), np.array([150.0] * 3))


def test_ac_with_zero_gamma_is_the_fixed_law_by_hand() -> None:
    ctrl = adaptive()
    command, state = ctrl.step(ctrl.init(MEAS.position_mm), MEAS, REF, 1e-3)
    x = [1.00, 1.05, 0.93]
    v = [20.0, 21.0, 19.5]
    x_mean = sum(x) / 3
    v_mean = sum(v) / 3
    kp, ks, k = [40.0, 35.0, 35.0], [30.0, 25.0, 25.0], [0.3, 0.4, 0.5]
    for i in range(3):
        e, de = 1.02 - x[i], 20.4 - v[i]
        es, des = x_mean - x[i], v_mean - v[i]
        z = de + kp[i] * e + ks[i] * es
        alpha = 150.0 + kp[i] * de + ks[i] * des
        t1, t2, d = THETA0[i]
        expected = t1 * alpha + t2 * v[i] + d + k[i] * z
        assert command[0, i] == pytest.approx(expected, rel=1e-12)
    # γ = 0: the estimates do not move.
    assert np.array_equal(state.estimates[0], THETA0)


def test_arc_without_robust_term_and_inactive_projection_is_ac(reference_path) -> None:
    from arcsync_core.simulate import simulate

    _, scenario, ctrls = build(reference_path)
    ac = ctrls["ac"]
    assert isinstance(ac, AdaptiveController)
    # A box so wide the projection never acts (the widest the declared ranges allow); ARC's
    # code path with the robust term off.
    wide_min = np.array([[r.minimum for r in THETA_RANGES]] * 3)
    wide_max = np.array([[r.maximum for r in THETA_RANGES]] * 3)
    wide = dataclasses.replace(
        ac,
        theta_min=wide_min,
        theta_max=wide_max,
        robust=False,
        projection=True,
        kind="arc",
    )
    ra = simulate(scenario, ac, 3, 5)
    rb = simulate(scenario, wide, 3, 5)
    assert np.array_equal(ra.traces.command_v, rb.traces.command_v)
    assert ra.traces.estimates is not None and rb.traces.estimates is not None
    assert np.array_equal(ra.traces.estimates, rb.traces.estimates)
    # The robust term on does change the command: the comparison above can fail.
    robust = dataclasses.replace(wide, robust=True)
    rc = simulate(scenario, robust, 3, 5)
    assert not np.array_equal(ra.traces.command_v, rc.traces.command_v)


@pytest.mark.parametrize("kind", ["pid", "ac", "arc"])
def test_ks_zero_decouples_the_axes(kind: str) -> None:
    def make(ks: float) -> PidController | AdaptiveController:
        if kind == "pid":
            return PidController([30.0] * 3, [300.0] * 3, [0.3] * 3, [ks] * 3)
        return adaptive(
            ks_1_s=[ks] * 3, robust=kind == "arc", projection=kind == "arc", kind=kind, gamma=np.full((3, 3), 1e-4)
        )

    other = Measurement(MEAS.position_mm + np.array([[0.2, 0.0, 0.0]]), MEAS.velocity_mm_s + np.array([[3.0, 0, 0]]))
    for ks, coupled in ((0.0, False), (25.0, True)):
        ctrl = make(ks)
        c1, s1 = ctrl.step(ctrl.init(MEAS.position_mm), MEAS, REF, 1e-3)
        c2, s2 = ctrl.step(ctrl.init(MEAS.position_mm), other, REF, 1e-3)
        assert c1[0, 0] != c2[0, 0]
        changed = not np.array_equal(c1[0, 1:], c2[0, 1:])
        assert changed == coupled, f"ks={ks}: axes 1-2 {'did not change' if coupled else 'changed'}"
        if isinstance(s1, AdaptiveState) and isinstance(s2, AdaptiveState) and not coupled:
            assert np.array_equal(s1.estimates[0, 1:], s2.estimates[0, 1:])


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    frac=st.lists(st.floats(0.0, 1.0), min_size=9, max_size=9),
    update=st.lists(finite, min_size=9, max_size=9),
)
def test_projection_keeps_estimates_in_box_and_passes_inside(frac: list[float], update: list[float]) -> None:
    est = BOX_LO + (BOX_HI - BOX_LO) * np.reshape(frac, (3, 3))
    upd = np.reshape(update, (3, 3)) * (BOX_HI - BOX_LO) * 1e-3
    projected = project_update(est, upd, BOX_LO, BOX_HI)
    stepped = np.clip(est + projected, BOX_LO, BOX_HI)
    assert np.all(stepped >= BOX_LO) and np.all(stepped <= BOX_HI)
    inside = (est > BOX_LO) & (est < BOX_HI)
    assert np.array_equal(projected[inside], upd[inside])
    # The discrete form the controller uses (clip of the raw step) is the same map.
    assert np.array_equal(stepped, np.clip(est + upd, BOX_LO, BOX_HI))


@settings(max_examples=100, deadline=None)
@given(
    x=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
    v=st.lists(st.floats(-500, 500), min_size=3, max_size=3),
    a=st.floats(-2000, 2000),
    steps=st.integers(1, 30),
)
def test_arc_estimates_never_leave_the_box(x: list[float], v: list[float], a: float, steps: int) -> None:
    ctrl = adaptive(gamma=np.array([[1e-3, 1e-2, 10.0]] * 3), robust=True, projection=True, kind="arc")
    meas = Measurement(np.array([x]), np.array([v]))
    ref = Reference(np.zeros(3), np.zeros(3), np.full(3, a))
    state = ctrl.init(meas.position_mm)
    for _ in range(steps):
        _, state = ctrl.step(state, meas, ref, 1e-3)
        assert np.all(state.estimates >= BOX_LO) and np.all(state.estimates <= BOX_HI)


def test_ac_without_projection_does_leave_the_box() -> None:
    """The same hammering as above drives AC out of the box: the property test can fail."""
    ctrl = adaptive(gamma=np.array([[1e-3, 1e-2, 10.0]] * 3), command_limit_v=1e6)
    meas = Measurement(np.array([[3.0, -2.0, 1.0]]), np.array([[300.0, -100.0, 50.0]]))
    ref = Reference(np.zeros(3), np.zeros(3), np.full(3, 1000.0))
    state = ctrl.init(meas.position_mm)
    for _ in range(30):
        _, state = ctrl.step(state, meas, ref, 1e-3)
    assert np.any(state.estimates < BOX_LO) or np.any(state.estimates > BOX_HI)


def test_saturated_axis_does_not_adapt() -> None:
    ctrl = adaptive(gamma=np.full((3, 3), 1e-3), command_limit_v=0.5)
    command, state = ctrl.step(ctrl.init(MEAS.position_mm), MEAS, REF, 1e-3)
    saturated = np.abs(command[0]) >= 0.5
    assert saturated.any()
    assert np.array_equal(state.estimates[0][saturated], THETA0[saturated])
