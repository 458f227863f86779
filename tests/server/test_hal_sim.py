"""The simulated HAL: replay equals simulate(), determinism, and every fault kind."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from arcsync_core.errors import ParameterError
from arcsync_core.plant import PlantParams, PlantTruth
from arcsync_core.simulate import Scenario, simulate
from server.config.building import build
from server.hal.base import Hal, HalFault, HalState
from server.hal.sim import FAULT_KINDS, FaultSpec, SimHal

DT = 1e-3
# Friction-free, unquantised axes so that a small command visibly moves every axis.
PLANT = PlantParams([0.0025] * 3, [0.05] * 3, coulomb_range_v=(0.0, 0.0), encoder_mm_per_count=0.0, dac_bits=0)
ONE = np.ones((1, 3))
TRUTH = PlantTruth(0.0025 * ONE, 0.05 * ONE, 0.0 * ONE, 0.0 * ONE)
PUSH = np.array([1.0, -1.0, 2.0])  # V: steady state 20, -20, 40 mm/s


@pytest.fixture(scope="module")
def reference(reference_path: Path) -> tuple[Scenario, dict[str, object]]:
    _, scenario, ctrls = build(reference_path)
    return scenario, dict(ctrls)


def hal(*faults: FaultSpec) -> SimHal:
    h = SimHal(PLANT, TRUTH, DT, faults=faults)
    h.enable()
    return h


def run(h: SimHal, ticks: range, command: np.ndarray = PUSH) -> list[np.ndarray]:
    """The loop's order per tick: read, then write; returns the readings."""
    out = []
    for k in ticks:
        out.append(h.read(k))
        h.write(k, command)
    return out


# --- equivalence with the core simulation --------------------------------------------------


def replay(scenario: Scenario, seed: int, command_v: np.ndarray) -> np.ndarray:
    start, _, _ = scenario.trajectory.sample(0.0)
    h = SimHal.from_seed(scenario.plant, scenario.sample_period_s, seed, start_mm=start)
    h.enable()
    measured = np.zeros_like(command_v)
    for k in range(command_v.shape[0]):
        measured[k] = h.read(k)
        h.write(k, command_v[k])
    return measured


@pytest.mark.parametrize("noise_mm", [0.0, 0.004])
def test_replaying_simulate_commands_reproduces_its_measurements_exactly(reference, noise_mm: float) -> None:
    scenario, ctrls = reference
    # With noise the per-read rng stream must line up too, not only the plant.
    scenario = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant, position_noise_mm=noise_mm))
    seed = 7
    result = simulate(scenario, ctrls["arc"], 1, seed, record_trials=1)
    assert result.success
    measured = replay(scenario, seed, result.traces.command_v[0])
    # The run must actually move, or equality would prove little.
    assert np.ptp(measured[:, 0]) > 20.0
    np.testing.assert_array_equal(measured, result.traces.measured_mm[0])


def test_from_seed_draws_the_plant_simulate_draws(reference) -> None:
    scenario, ctrls = reference
    one = simulate(scenario, ctrls["pid"], 1, 3, record_trials=1)
    h = SimHal.from_seed(scenario.plant, scenario.sample_period_s, 3)
    for name in ("theta1_v_s2_mm", "theta2_v_s_mm", "coulomb_v", "static_v"):
        np.testing.assert_array_equal(getattr(h.truth, name), getattr(one.truth, name))
    # simulate draws each parameter as one (n, 3) block: trial 1 of a 3-trial run needs n_trials.
    three = simulate(scenario, ctrls["pid"], 3, 3, record_trials=1)
    h1 = SimHal.from_seed(scenario.plant, scenario.sample_period_s, 3, trial=1, n_trials=3)
    np.testing.assert_array_equal(h1.truth.theta2_v_s_mm, three.truth.theta2_v_s_mm[1:2])
    np.testing.assert_array_equal(h1.truth.coulomb_v, three.truth.coulomb_v[1:2])
    with pytest.raises(ParameterError, match="trial: 3"):
        SimHal.from_seed(scenario.plant, scenario.sample_period_s, 3, trial=3, n_trials=3)


def test_same_seed_same_readings_other_seed_other_plant(reference) -> None:
    scenario, _ = reference
    plant = dataclasses.replace(scenario.plant, position_noise_mm=0.01)

    def readings(seed: int) -> tuple[np.ndarray, PlantTruth]:
        h = SimHal.from_seed(plant, DT, seed)
        h.enable()
        return np.array(run(h, range(200), np.array([2.0, 3.0, -4.0]))), h.truth

    a, ta = readings(4)
    b, _ = readings(4)
    c, tc = readings(5)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(ta.theta1_v_s2_mm, tc.theta1_v_s2_mm)
    assert not np.array_equal(a, c)


def test_satisfies_the_hal_protocol() -> None:
    h: Hal = SimHal(PLANT, TRUTH, DT)
    assert h.info.kind == "sim"
    assert "seed 0" in h.info.description
    assert h.state is HalState.DISABLED


# --- enable / disable ----------------------------------------------------------------------


def test_disabled_command_moves_nothing() -> None:
    h = SimHal(PLANT, TRUTH, DT, start_mm=np.array([1.0, 2.0, 3.0]))
    run(h, range(100))
    np.testing.assert_array_equal(h.true_position_mm, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(h.last_drive_v, np.zeros(3))
    h.enable()
    run(h, range(100, 200))
    assert np.all(np.abs(h.true_position_mm - [1.0, 2.0, 3.0]) > 0.1)
    np.testing.assert_array_equal(h.last_drive_v, PUSH)
    h.disable()
    assert h.state is HalState.DISABLED
    np.testing.assert_array_equal(h.last_drive_v, np.zeros(3))
    h.write(200, PUSH)
    np.testing.assert_array_equal(h.last_drive_v, np.zeros(3))


def test_write_applies_the_dac_model() -> None:
    plant = dataclasses.replace(PLANT, dac_bits=12, command_limit_v=10.0)
    h = SimHal(plant, TRUTH, DT)
    h.enable()
    h.write(0, np.array([25.0, -0.0031, 0.001]))
    step = 20.0 / 4096
    np.testing.assert_allclose(h.last_drive_v, [10.0, -step, 0.0])


def test_bad_command_and_closed_hal_are_refused() -> None:
    h = hal()
    with pytest.raises(ParameterError, match="command_v"):
        h.write(0, np.array([1.0, math.nan, 0.0]))
    with pytest.raises(ParameterError, match="command_v"):
        h.write(0, np.ones(2))
    with pytest.raises(ParameterError, match="tick: -1"):
        h.read(-1)
    h.close()
    h.disable()  # always succeeds
    with pytest.raises(HalFault) as err:
        h.read(0)
    assert err.value.code == "closed"


# --- faults --------------------------------------------------------------------------------


@pytest.mark.parametrize("timed", [True, False])
def test_stuck_axis_holds_while_the_others_move(timed: bool) -> None:
    spec = FaultSpec("stuck_axis", axis=1, at_s=50 * DT)
    h = hal(spec) if timed else hal()
    run(h, range(50))
    if not timed:
        h.inject("stuck_axis", axis=1)
    held = h.true_position_mm
    assert abs(held[1]) > 0.1  # it had moved before it seized
    run(h, range(50, 150))
    assert h.true_position_mm[1] == held[1]
    assert h.true_velocity_mm_s[1] == 0.0
    assert np.all(np.abs(h.true_position_mm[[0, 2]] - held[[0, 2]]) > 1.0)
    assert h.active_faults == ("stuck_axis:axis1",)
    h.reset()  # physical: a reset does not free it
    h.enable()
    run(h, range(150, 160))
    assert h.true_position_mm[1] == held[1]


@pytest.mark.parametrize("timed", [True, False])
def test_encoder_jump_offsets_only_that_axis(timed: bool) -> None:
    ref = hal()
    h = hal(FaultSpec("encoder_jump", axis=2, at_s=30 * DT, jump_mm=-0.75)) if timed else hal()
    before = run(h, range(30))
    np.testing.assert_array_equal(before, run(ref, range(30)))
    if not timed:
        h.inject("encoder_jump", axis=2, jump_mm=-0.75)
    after = np.array(run(h, range(30, 60)))
    expected = np.array(run(ref, range(30, 60)))
    np.testing.assert_array_equal(after[:, :2], expected[:, :2])
    np.testing.assert_allclose(after[:, 2], expected[:, 2] - 0.75, rtol=0, atol=1e-12)
    # Only the reading is wrong: the axis itself went where the clean one did.
    np.testing.assert_array_equal(h.true_position_mm, ref.true_position_mm)


def test_timed_fault_starts_exactly_at_its_tick() -> None:
    h = hal(FaultSpec("feedback_loss", at_s=0.02))
    run(h, range(20))
    with pytest.raises(HalFault):
        h.read(20)


@pytest.mark.parametrize("timed", [True, False])
def test_feedback_loss_raises_hal_fault_and_reset_clears_it(timed: bool) -> None:
    h = hal(FaultSpec("feedback_loss", axis=0, at_s=10 * DT)) if timed else hal()
    run(h, range(10))
    if not timed:
        h.inject("feedback_loss", axis=0)
    with pytest.raises(HalFault) as err:
        h.read(10)
    assert err.value.code == "feedback_loss"
    assert err.value.axis == 0
    assert "axis 0" in err.value.message
    assert h.active_faults == ("feedback_loss:axis0",)
    with pytest.raises(HalFault):
        h.read(11)
    h.reset()
    assert h.state is HalState.DISABLED
    assert h.active_faults == ()
    # A timed spec in the past does not trigger again once cleared.
    h.read(12)
    h.read(500)


def test_feedback_loss_of_the_whole_machine_has_no_axis() -> None:
    h = hal()
    h.inject("feedback_loss")
    with pytest.raises(HalFault) as err:
        h.read(0)
    assert err.value.code == "feedback_loss"
    assert err.value.axis is None


@pytest.mark.parametrize("timed", [True, False])
def test_drive_fault_zeroes_the_drive_refuses_enable_until_reset(timed: bool) -> None:
    h = hal(FaultSpec("drive_fault", axis=2, at_s=40 * DT)) if timed else hal()
    run(h, range(40))
    if not timed:
        h.inject("drive_fault", axis=2)
    h.read(40)
    assert h.state is HalState.FAULT
    pos = h.true_position_mm
    vel = h.true_velocity_mm_s
    with pytest.raises(HalFault) as err:
        h.write(40, PUSH)
    assert err.value.code == "drive_fault"
    assert err.value.axis == 2
    assert "axis 2" in err.value.message
    np.testing.assert_array_equal(h.last_drive_v, np.zeros(3))
    # 0 V applied: the frictionless axes coast and slow down, none is driven further.
    assert np.all(np.abs(h.true_velocity_mm_s) < np.abs(vel))
    assert np.all(np.sign(h.true_position_mm - pos) == np.sign(vel))
    with pytest.raises(HalFault) as err:
        h.enable()
    assert err.value.code == "drive_fault"
    h.disable()
    assert h.state is HalState.FAULT  # stays latched until reset
    h.reset()
    assert h.state is HalState.DISABLED
    assert h.active_faults == ()
    h.enable()
    assert h.state is HalState.ENABLED
    run(h, range(41, 1000))  # a timed spec in the past does not re-trigger
    assert h.state is HalState.ENABLED


def test_drive_fault_defaults_to_axis_0() -> None:
    assert FaultSpec("drive_fault").axis == 0
    h = hal()
    h.inject("drive_fault")
    with pytest.raises(HalFault) as err:
        h.write(0, PUSH)
    assert err.value.axis == 0


def test_on_demand_spec_never_triggers_by_itself() -> None:
    spec = FaultSpec("feedback_loss")
    h = hal(spec)
    run(h, range(100))
    assert h.armed_faults == (spec,)
    assert h.active_faults == ()


def test_every_fault_kind_is_covered() -> None:
    assert set(FAULT_KINDS) == {
        "feedback_loss",
        "encoder_jump",
        "stuck_axis",
        "drive_fault",
        "software_error",
        "estop_input",
        "estop_release",
    }


def test_a_software_error_raises_once_from_the_next_read() -> None:
    h = hal()
    h.read(0)
    h.inject("software_error")
    with pytest.raises(RuntimeError, match="injected software error"):
        h.read(1)
    assert np.all(np.isfinite(h.read(2)))
    assert h.active_faults == ()


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"kind": "stuck_axis", "axis": 3}, r"fault\.axis: 3 must be in \[0, 2\]"),
        ({"kind": "encoder_jump", "axis": -1}, r"fault\.axis: -1 must be in \[0, 2\]"),
        ({"kind": "stuck_axis"}, r"fault\.axis: None must be an axis in \[0, 2\] for stuck_axis"),
        ({"kind": "encoder_jump"}, r"fault\.axis: None must be an axis in \[0, 2\] for encoder_jump"),
        ({"kind": "encoder_jump", "axis": 0, "jump_mm": math.nan}, r"fault\.jump_mm: nan must be finite"),
        ({"kind": "encoder_jump", "axis": 0, "jump_mm": math.inf}, r"fault\.jump_mm: inf must be finite"),
        ({"kind": "drive_fault", "at_s": -0.1}, r"fault\.at_s: -0\.1 must be finite and >= 0"),
        ({"kind": "drive_fault", "at_s": math.nan}, r"fault\.at_s: nan must be finite"),
        ({"kind": "power_cut"}, r"fault\.kind: 'power_cut' must be one of feedback_loss"),
        ({"kind": "stuck_axis", "axis": True}, r"fault\.axis: True must be an integer"),
    ],
)
def test_bad_fault_spec_names_field_value_and_bound(kwargs: dict[str, object], pattern: str) -> None:
    with pytest.raises(ParameterError, match=pattern):
        FaultSpec(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (("stuck_axis", 3), r"fault\.axis: 3 must be in \[0, 2\]"),
        (("stuck_axis", None), r"fault\.axis: None must be an axis"),
        (("encoder_jump", 1, math.nan), r"fault\.jump_mm: nan must be finite"),
        (("brownout", 0), r"fault\.kind: 'brownout' must be one of"),
    ],
)
def test_bad_inject_arguments_raise_and_change_nothing(args: tuple[object, ...], pattern: str) -> None:
    h = hal()
    with pytest.raises(ParameterError, match=pattern):
        h.inject(*args)  # type: ignore[arg-type]
    assert h.active_faults == ()
    assert h.state is HalState.ENABLED


def test_bad_constructor_arguments() -> None:
    two = PlantTruth(np.ones((2, 3)), np.ones((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ParameterError, match="truth: has 2 trials"):
        SimHal(PLANT, two, DT)
    with pytest.raises(ParameterError, match=r"sample_period_s: 0\.0"):
        SimHal(PLANT, TRUTH, 0.0)
    with pytest.raises(ParameterError, match="start_mm"):
        SimHal(PLANT, TRUTH, DT, start_mm=np.zeros(2))


# --- a drive's one-period command lag ------------------------------------------------------------


def test_a_lagged_hal_applies_each_command_one_write_later() -> None:
    """With ``command_lag_cycles=1`` the plant sees exactly the undelayed HAL's commands shifted by
    one write (the first write applies 0 V), so its readings trail by one period."""
    commands = [PUSH * (1 + 0.1 * k) for k in range(30)]
    lagged = SimHal(PLANT, TRUTH, DT, command_lag_cycles=1)
    prompt = SimHal(PLANT, TRUTH, DT)
    lagged.enable()
    prompt.enable()
    lagged_reads, prompt_reads = [], []
    for k, command in enumerate(commands):
        lagged_reads.append(lagged.read(k))
        lagged.write(k, command)
        prompt_reads.append(prompt.read(k))
        prompt.write(k, np.zeros(3) if k == 0 else commands[k - 1])
    np.testing.assert_array_equal(np.array(lagged_reads), np.array(prompt_reads))
    assert np.all(lagged_reads[1] == 0.0) and np.all(np.abs(lagged_reads[2]) > 0)


def test_disabling_a_lagged_hal_drops_the_queued_command() -> None:
    h = SimHal(PLANT, TRUTH, DT, command_lag_cycles=1)
    h.enable()
    h.write(0, PUSH)  # queued: would act during the next period
    h.disable()
    h.write(1, PUSH)
    h.enable()
    h.write(2, np.zeros(3))
    assert np.all(h.read(3) == 0.0)  # nothing ever acted: the axes never moved
    with pytest.raises(ParameterError, match="command_lag_cycles: 2 must be 0 or 1"):
        SimHal(PLANT, TRUTH, DT, command_lag_cycles=2)
