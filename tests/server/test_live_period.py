"""The period in one compiled call: ``live_period`` computes what the numpy APIs compute (estimator
step, command-lag prediction, controller step, screens) bit for bit, on state it updates in place;
the sim HAL's compiled write moves the plant as ``dac_output`` + ``plant_step`` do; a move's
metrics taken a period at a time equal ``add``'s; the machine keeps state arrays of its own."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from arcsync_core.controllers import AdaptiveController, AdaptiveState, Measurement, PidState, Reference
from arcsync_core.errors import ParameterError
from arcsync_core.estimators import ESTIMATORS, VelocityEstimator
from arcsync_core.kernel.live_kernel import VELOCITY_NOT_FINITE, idle_period, live_period
from arcsync_core.kernel.period_kernel import screen_period
from arcsync_core.metrics import MetricsAccumulator
from arcsync_core.plant import PlantState, dac_output, plant_step, trial_truth
from server.hal.sim import SimHal
from server.loop.shared import RING_COLUMNS, TelemetryRing
from server.machine.commands import Enable, QueueMove
from server.machine.lag import lag_compensated
from server.machine.machine import Machine
from server.machine.moves import MoveRequest
from server.machine.step import PeriodStep
from server.machine.trace import ESTIMATES_AT, N_COLUMNS, VECTORS_AT
from tests.server.test_loop_period import CONTROLLERS, LIMITS, SCENARIO

DT_S = SCENARIO.sample_period_s


def _inputs(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A period's measurement (1, 3) and reference (3,) ×3 near a moving reference."""
    xd = np.array([10.0, 12.0, 14.0]) + 0.03 * k + rng.normal(0.0, 0.5, 3)
    vd = 30.0 + rng.normal(0.0, 5.0, 3)
    ad = rng.normal(0.0, 300.0, 3)
    measured = (xd - rng.normal(0.02, 0.05, 3))[None, :]
    return measured, xd, vd, ad


@pytest.mark.parametrize("estimator_kind", ESTIMATORS)
@pytest.mark.parametrize("kind", ["arc", "ac", "pid"])
@pytest.mark.parametrize("lag_s", [0.0, DT_S])
def test_the_live_period_is_the_numpy_apis_period(estimator_kind: str, kind: str, lag_s: float) -> None:
    controller = CONTROLLERS[kind]
    estimator = VelocityEstimator(kind=estimator_kind)  # type: ignore[arg-type]
    model_controller = CONTROLLERS["arc"]
    assert isinstance(model_controller, AdaptiveController)
    rng = np.random.default_rng(7)
    start = np.array([[10.0, 12.0, 14.0]])
    # The numpy APIs' states (new objects every period) and the live period's (updated in place).
    est_state, ctrl_state = estimator.init(start), controller.init(start)
    live_est, live_ctrl = estimator.init(start), controller.init(start)
    step = PeriodStep(DT_S, lag_s)
    setup = step.prepare(controller, estimator)
    no_estimates = np.full((1, 3, 3), np.nan)
    bounds = LIMITS.bounds
    peak, live_peak = np.zeros(3), np.zeros(3)
    last_command = live_last_command = np.zeros((1, 3))
    for k in range(300):
        measured, xd, vd, ad = _inputs(rng, k)
        # The numpy path, as the machine ran it before.
        velocity, est_state = estimator.step(est_state, measured, DT_S, ad)
        estimates_before = ctrl_state.estimates if isinstance(ctrl_state, AdaptiveState) else None
        if lag_s:
            model = estimates_before if estimates_before is not None else model_controller.theta0[None, ...]
            measurement, reference = lag_compensated(lag_s, measured, velocity, last_command, model, (xd, vd, ad))
        else:
            measurement, reference = Measurement(measured, velocity), Reference(xd, vd, ad)
        command, ctrl_state = controller.step(ctrl_state, measurement, reference, DT_S)
        adaptive = isinstance(ctrl_state, AdaptiveState)
        estimates = ctrl_state.estimates if isinstance(ctrl_state, AdaptiveState) else no_estimates
        errors, row = np.empty((2, 1, 3)), np.zeros(N_COLUMNS)
        verdict = screen_period(
            xd, vd, measured, velocity, command, estimates, adaptive, bounds.packed, bounds.screens, peak,
            errors, row, VECTORS_AT, ESTIMATES_AT,
        )  # fmt: skip
        # The live period on its own state.
        live_theta = live_ctrl.estimates if isinstance(live_ctrl, AdaptiveState) else no_estimates
        integral = live_ctrl.integral_mm_s if isinstance(live_ctrl, PidState) else step.no_integral
        if lag_s:
            live_model = live_theta if isinstance(live_ctrl, AdaptiveState) else model_controller.theta0[None, ...]
        else:
            live_model = live_theta
        live_command, live_errors, live_row = np.empty((1, 3)), np.empty((2, 1, 3)), np.zeros(N_COLUMNS)
        live_verdict = live_period(
            setup, live_est.position_mm, live_est.velocity_mm_s, measured, xd, vd, ad, DT_S,
            controller.kernel_params(), live_last_command, live_model, integral, live_theta, live_command,
            step.scratch, bounds.packed, bounds.screens, live_peak, live_errors, live_row, VECTORS_AT, ESTIMATES_AT,
        )  # fmt: skip
        assert live_verdict == verdict
        assert np.array_equal(live_est.velocity_mm_s, velocity)
        assert np.array_equal(live_est.position_mm, est_state.position_mm)
        assert np.array_equal(live_command, command)
        if isinstance(ctrl_state, AdaptiveState):
            assert isinstance(live_ctrl, AdaptiveState)
            assert np.array_equal(live_ctrl.estimates, ctrl_state.estimates)
        else:
            assert isinstance(live_ctrl, PidState) and isinstance(ctrl_state, PidState)
            assert np.array_equal(live_ctrl.integral_mm_s, ctrl_state.integral_mm_s)
        assert np.array_equal(live_errors, errors)
        assert np.array_equal(live_peak, peak, equal_nan=True)
        assert np.array_equal(live_row, row, equal_nan=True)
        last_command, live_last_command = command, live_command


def test_a_velocity_that_is_not_finite_stops_the_period_before_the_controller() -> None:
    controller, estimator = CONTROLLERS["arc"], SCENARIO.estimator
    start = np.zeros((1, 3))
    est, ctrl = estimator.init(start), controller.init(start)
    assert isinstance(ctrl, AdaptiveState)
    theta_before = ctrl.estimates.copy()
    step = PeriodStep(DT_S, 0.0)
    setup = step.prepare(controller, estimator)
    measured = np.array([[0.0, np.nan, 0.0]])
    command, errors, row, peak = np.full((1, 3), 7.0), np.empty((2, 1, 3)), np.zeros(N_COLUMNS), np.zeros(3)
    zero = np.zeros(3)
    bounds = LIMITS.bounds
    verdict = live_period(
        setup, est.position_mm, est.velocity_mm_s, measured, zero, zero, zero, DT_S, controller.kernel_params(),
        np.zeros((1, 3)), ctrl.estimates, step.no_integral, ctrl.estimates, command, step.scratch, bounds.packed,
        bounds.screens, peak, errors, row, VECTORS_AT, ESTIMATES_AT,
    )  # fmt: skip
    assert verdict == VELOCITY_NOT_FINITE
    assert np.array_equal(ctrl.estimates, theta_before)  # the controller did not step
    assert np.array_equal(command, np.full((1, 3), 7.0))
    idle = idle_period(setup, est.position_mm, est.velocity_mm_s, measured, zero, DT_S, ctrl.estimates, row, 4, 22)
    assert idle == VELOCITY_NOT_FINITE


@pytest.mark.parametrize("lag_cycles", [0, 1])
def test_the_sim_hals_write_moves_the_plant_as_dac_and_plant_step_do(lag_cycles: int) -> None:
    plant = SCENARIO.plant
    hal = SimHal.from_seed(plant, DT_S, 3, command_lag_cycles=lag_cycles)
    truth = trial_truth(plant, 3, 0, None)
    state = PlantState.at_rest(1, np.zeros(3))
    queued = np.zeros((1, 3))
    rng = np.random.default_rng(1)
    hal.enable()
    for tick in range(1500):
        if tick == 700:
            hal.inject("stuck_axis", 2)
            state.velocity_mm_s[0, 2] = 0.0
        if tick == 1200:
            hal.disable()
        command = rng.normal(0.0, 4.0, 3) * (1.0 if tick % 300 < 150 else 0.05)
        hal.write(tick, command)
        enabled = tick < 1200
        drive = dac_output(plant, command[None, :]) if enabled else np.zeros((1, 3))
        if lag_cycles:
            drive, queued = (queued, drive) if enabled else (np.zeros((1, 3)), np.zeros((1, 3)))
        held = state.position_mm.copy()
        state = plant_step(plant, truth, state, drive, tick * DT_S, DT_S)
        if tick >= 700:
            state.position_mm[0, 2] = held[0, 2]
            state.velocity_mm_s[0, 2] = 0.0
        assert np.array_equal(hal.last_drive_v, drive[0])
        assert np.array_equal(hal.true_position_mm, state.position_mm[0]), tick
        assert np.array_equal(hal.true_velocity_mm_s, state.velocity_mm_s[0]), tick


def test_the_sim_hal_refuses_a_command_that_is_not_finite_and_changes_nothing() -> None:
    hal = SimHal.from_seed(SCENARIO.plant, DT_S, 0)
    hal.enable()
    hal.write(0, np.array([2.0, 2.0, 2.0]))
    before = (hal.true_position_mm, hal.true_velocity_mm_s, hal.last_drive_v)
    with pytest.raises(ParameterError, match="command_v"):
        hal.write(1, np.array([1.0, np.inf, 1.0]))
    after = (hal.true_position_mm, hal.true_velocity_mm_s, hal.last_drive_v)
    assert all(np.array_equal(b, a) for b, a in zip(before, after, strict=True))


@pytest.mark.parametrize("with_estimates", [True, False])
def test_a_period_at_a_time_the_metrics_are_adds(with_estimates: bool) -> None:
    box = (np.full((3, 3), -1.0), np.full((3, 3), 1.0)) if with_estimates else None
    by_add, by_period = MetricsAccumulator(1, box, 10.0), MetricsAccumulator(1, box, 10.0)
    rng = np.random.default_rng(2)
    for _ in range(500):
        errors = rng.normal(0.0, 0.1, (2, 1, 3))
        command = np.clip(rng.normal(0.0, 8.0, (1, 3)), -10.0, 10.0)
        estimates = rng.normal(0.0, 0.5, (1, 3, 3)) if with_estimates else None
        by_add.add(errors[0], errors[1], command, command, estimates)
        by_period.add_period(errors, command, estimates)
    final = np.zeros((1, 3))
    got, expected = by_period.finish(final, final), by_add.finish(final, final)
    for field in dataclasses.fields(got):
        a, b = getattr(got, field.name), getattr(expected, field.name)
        assert (a is None and b is None) or np.array_equal(a, b), field.name


def test_the_machine_keeps_controller_states_of_its_own() -> None:
    hal = SimHal.from_seed(SCENARIO.plant, DT_S, 0, start_mm=np.zeros(3))
    machine = Machine(hal, CONTROLLERS, "arc", SCENARIO.estimator, LIMITS, DT_S)
    machine.cycle()
    machine.handle(Enable())
    machine.handle(QueueMove(MoveRequest(1, (5.0, 5.0, 5.0), duration_s=0.5)))
    for _ in range(100):
        machine.cycle()
    given = machine.controller_state
    assert isinstance(given, AdaptiveState)
    mine = given.estimates.copy()
    machine.controller_state = AdaptiveState(mine)
    mine[:] = 99.0  # the caller's array is not the machine's
    state = machine.controller_state
    assert isinstance(state, AdaptiveState) and not np.any(state.estimates == 99.0)
    for _ in range(10):
        machine.cycle()
    assert machine.fault is None
    with pytest.raises(ParameterError, match=r"\(1, 3, 3\)"):
        machine.controller_state = AdaptiveState(np.zeros((3, 3)))
    with pytest.raises(ParameterError, match=r"\(1, 3\)"):
        machine.controller_state = dataclasses.replace(PidState(np.zeros((1, 3))), integral_mm_s=np.zeros(3))


def test_pretouching_the_ring_leaves_its_rows_as_they_were() -> None:
    ring = TelemetryRing(1000)
    try:
        rows = np.random.default_rng(0).normal(size=(5, RING_COLUMNS))
        for row in rows:
            ring.write(row)
        ring.pretouch()
        got, _, lost = ring.read_since(0)
        assert lost == 0 and np.array_equal(got, rows)
    finally:
        ring.close()
