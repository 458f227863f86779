"""Fail-safe motion on the machine itself, stepped in-process on the sim HAL (no HTTP, no clock).

The safety envelope: the reference never leaves the soft limits, the measured position never
passes them by more than the margin, every stop is planned to end inside them and at rest, and
every new trip zeroes the command, disables the HAL and latches.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from arcsync_core.controllers import AdaptiveState, PidState
from arcsync_core.errors import ParameterError
from arcsync_core.feasibility import shortest_duration_s
from arcsync_core.trajectory import plan_move
from server.config.building import build
from server.hal.base import HalState
from server.hal.sim import SimHal
from server.machine.commands import CancelMove, Disable, Enable, Estop, JogAxes, QueueMove, Reset, SetController, Stop
from server.machine.machine import Machine
from server.machine.moves import MoveRequest
from server.machine.refusal import CommandRefused, Reason
from server.machine.safety import safety_limits
from server.machine.trace import COL, MachineState, row_vector
from tests.paths import REFERENCE, shipped_configs

REF = REFERENCE
CFG, SCENARIO, CONTROLLERS = build(REF)
LIMITS = safety_limits(CFG)
LO, HI = LIMITS.soft_min_mm, LIMITS.soft_max_mm
PROPERTY_EXAMPLES = int(os.environ.get("ARCSYNC_PROPERTY_EXAMPLES", "600"))
"""Examples of the property test: the suite runs 600 (about 2.5 min); set the variable for longer runs."""


def machine_on(seed: int = 0, trial: int = 0, start_mm: float = 0.0, **limits: object) -> Machine:
    """A machine of the reference config on plant ``trial`` of ``seed``'s draw, enabled at ``start_mm``."""
    hal = SimHal.from_seed(SCENARIO.plant, SCENARIO.sample_period_s, seed, trial=trial, start_mm=np.full(3, start_mm))
    machine = Machine(
        hal,
        CONTROLLERS,
        CFG.loop.controller,
        SCENARIO.estimator,
        dataclasses.replace(LIMITS, **limits),
        SCENARIO.sample_period_s,
        CFG.loop.settle_s,
    )
    for _ in range(3):
        machine.cycle()
    machine.handle(Enable())
    return machine


def move(
    machine: Machine, targets: float | tuple[float, float, float], duration_s: float, profile: str = "cycloidal"
) -> int:
    target = (targets,) * 3 if isinstance(targets, float | int) else targets
    request = MoveRequest(
        machine.tick + 1_000_000,
        tuple(float(t) for t in target),
        profile,  # type: ignore[arg-type]
        duration_s,
    )
    machine.handle(QueueMove(request))
    return request.id


def run(machine: Machine, seconds: float) -> np.ndarray:
    return np.array([machine.cycle() for _ in range(round(seconds / machine.dt_s))])


def cols(rows: np.ndarray, name: str) -> np.ndarray:
    start = COL[f"{name}_0"]
    return rows[:, start : start + 3]


def assert_inside(rows: np.ndarray) -> None:
    """The reference inside the soft limits while under control (disabled rows show the measured
    position there; a braking reference outside would have tripped ``soft_limit``, which the
    callers rule out), the axes inside them plus the margin always."""
    codes = rows[:, COL["state"]]
    under_control = np.isin(
        codes, [list(MachineState).index(MachineState.ENABLED), list(MachineState).index(MachineState.MOVING)]
    )
    desired = cols(rows[under_control], "desired_mm")
    measured = cols(rows, "measured_mm")
    assert np.all(desired >= LO - 1e-6) and np.all(desired <= HI + 1e-6), (desired.min(), desired.max())
    margin = LIMITS.soft_limit_margin_mm
    assert np.all(measured >= LO - margin) and np.all(measured <= HI + margin), (measured.min(), measured.max())


# ---- the property test ---------------------------------------------------------------------

ACTIONS = st.one_of(
    st.tuples(
        st.just("move"),
        st.one_of(
            st.floats(-5.0, 105.0),
            st.sampled_from([-5.0, -4.5, 104.5, 105.0]),
            st.tuples(st.floats(-5.0, 105.0), st.floats(-5.0, 105.0), st.floats(-5.0, 105.0)),
        ),
        st.floats(0.02, 1.2),
        st.sampled_from(["cycloidal", "trapezoidal", "scurve"]),
    ),
    st.tuples(st.just("stop")),
    st.tuples(st.just("jog"), st.sampled_from([-1, 1]), st.floats(1.0, 50.0), st.integers(0, 6)),
    st.tuples(st.just("release")),
    st.tuples(st.just("estop")),
    st.tuples(st.just("disable")),
    st.tuples(st.just("recover")),
)


def _apply(machine: Machine, action: tuple[object, ...]) -> list[np.ndarray]:
    """Carry out one action (refusals are part of the game); the rows it ran."""
    rows: list[np.ndarray] = []
    kind = action[0]
    try:
        if kind == "move":
            _, targets, duration, profile = action
            move(machine, targets, float(duration), str(profile))  # type: ignore[arg-type]
        elif kind == "stop":
            machine.handle(Stop())
        elif kind == "jog":
            _, direction, speed, renewals = action
            for _ in range(int(renewals) + 1):  # type: ignore[call-overload]
                machine.handle(JogAxes(direction, speed, 0.3))
                rows.extend(machine.cycle() for _ in range(100))
        elif kind == "release":
            machine.handle(JogAxes(0, 1.0, 0.3))
        elif kind in ("estop", "disable"):
            machine.handle(Estop() if kind == "estop" else Disable())
        elif kind == "recover":
            if machine.state in (MachineState.FAULT, MachineState.ESTOP):
                machine.handle(Reset())
            machine.handle(Enable())
    except CommandRefused:
        pass
    return rows


# No shrinking: an example runs a few simulated seconds, and shrinking one took over five
# minutes; the failing example is printed as generated.
@settings(
    max_examples=PROPERTY_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    phases=(Phase.explicit, Phase.reuse, Phase.generate),
    print_blob=True,
)
@given(
    seed=st.integers(0, 2**16),
    trial=st.integers(0, 99),
    start=st.floats(0.0, 100.0),
    steps=st.lists(st.tuples(ACTIONS, st.integers(0, 300)), min_size=1, max_size=6),
)
def test_random_sequences_keep_the_envelope_and_end_at_rest(
    seed: int, trial: int, start: float, steps: list[tuple[tuple[object, ...], int]]
) -> None:
    machine = machine_on(seed, trial, start)
    rows: list[np.ndarray] = []
    for action, wait_ticks in steps:
        rows.extend(_apply(machine, action))
        rows.extend(machine.cycle() for _ in range(wait_ticks))
    # Whatever was going on, stop it and let it end: the machine must come to rest by itself.
    _apply(machine, ("stop",))
    _apply(machine, ("release",))
    rows.extend(run(machine, 1.2 + LIMITS.brake_timeout_s))
    trace = np.array(rows)
    assert_inside(trace)
    trips = [e for e in machine.events if e["type"] == "trip"]
    assert not [t for t in trips if t["code"] in ("soft_limit", "overspeed", "nan", "loop_error")], trips
    assert machine.current is None and machine.jog is None and machine.braking is None and not machine.queue
    assert machine.state is not MachineState.MOVING
    # At rest: over the last 0.2 s no axis moved more than a few encoder counts.
    last = cols(trace[-200:], "measured_mm")
    assert np.all(np.ptp(last, axis=0) < 0.1), np.ptp(last, axis=0)


# ---- stops near the limit --------------------------------------------------------------------


def test_a_stop_at_every_tick_of_a_fast_moves_last_100_ms_stays_inside_the_limit() -> None:
    """A move that ends 0.5 mm inside the soft limit, as fast as the plant check allows, stopped at
    each of its last 100 periods: neither the reference nor the axes pass the limit."""
    base = machine_on(start_mm=84.0)
    start, target = np.full(3, 84.0), HI - 0.5
    probe = plan_move(start, target, "trapezoidal", duration_s=1.0)
    duration = shortest_duration_s(probe, base.worst_plant(), np.full(3, LIMITS.feedforward_share * 10.0)) * 1.01
    move(base, tuple(target), duration, "trapezoidal")
    end_tick = base.tick + round(duration / base.dt_s)
    run(base, (end_tick - 100 - base.tick) * base.dt_s)
    worst = -math.inf
    for k in range(100):
        machine = copy.deepcopy(base)
        run(machine, k * machine.dt_s)
        machine.handle(Stop())
        rows = run(machine, 0.8)
        assert_inside(rows)
        assert np.all(cols(rows, "desired_mm") <= HI[None, :])
        assert np.all(cols(rows, "measured_mm") < HI[None, :]), k
        worst = max(worst, float(np.max(cols(rows, "measured_mm"))))
        assert machine.state is MachineState.ENABLED and machine.fault is None
    assert worst <= float(HI[0])


def test_a_stop_is_never_gentler_than_the_move_it_interrupts() -> None:
    machine = machine_on()
    # A short move whose own deceleration (≈ 1,070 mm/s²) is well above stop_deceleration_mm_s2 (500).
    move(machine, 2.0, 0.1, "trapezoidal")
    run(machine, 0.06)
    _, v, _ = machine.current.move.sample(machine.t_s)  # type: ignore[union-attr]
    _, a_peak, _ = machine.current.move.peaks()  # type: ignore[union-attr]
    assert np.all(a_peak > LIMITS.stop_deceleration_mm_s2)
    machine.handle(Stop())
    ramp = machine.current.move  # type: ignore[union-attr]
    assert np.all(np.abs(v) / ramp.duration_s >= a_peak * (1 - 1e-9))
    assert ramp.duration_s <= float(np.max(np.abs(v) / a_peak)) + 1e-12


def test_a_jog_into_a_limit_stops_inside_it() -> None:
    machine = machine_on(start_mm=100.0)
    rows = []
    for _ in range(20):
        machine.handle(JogAxes(1, 40.0, 0.3))
        rows.extend(machine.cycle() for _ in range(100))
    rows.extend(run(machine, 1.0))
    assert_inside(np.array(rows))
    assert machine.state is MachineState.ENABLED


# ---- refusals ----------------------------------------------------------------------------


def test_a_move_the_plant_cannot_follow_is_refused_naming_axis_volts_limit_and_shortest_duration() -> None:
    machine = machine_on()
    with pytest.raises(CommandRefused) as refused:
        move(machine, 104.0, 1.0, "trapezoidal")
    message = str(refused.value)
    assert refused.value.reason is Reason.INVALID
    assert "axis 1" in message and "V" in message and "0.9 × 10 V = 9 V" in message
    shortest = float(message.split("the shortest duration_s that passes is ")[1].split(" s")[0])
    assert 1.5 < shortest < 2.5
    assert not machine.queue and machine.state is MachineState.ENABLED
    # The duration it names passes, and the one just under it does not.
    move(machine, 104.0, shortest, "trapezoidal")
    machine.handle(CancelMove(machine.queue[-1].id))
    with pytest.raises(CommandRefused):
        move(machine, 104.0, shortest * 0.99, "trapezoidal")


@pytest.mark.parametrize("config", shipped_configs(), ids=lambda p: p.stem)
def test_every_shipped_configs_reference_move_passes_the_plant_check(config: Path) -> None:
    cfg, scenario, controllers = build(config)
    hal = SimHal.from_seed(scenario.plant, scenario.sample_period_s, 0)
    machine = Machine(
        hal, controllers, cfg.loop.controller, scenario.estimator, safety_limits(cfg), scenario.sample_period_s
    )
    t = cfg.trajectory
    if t.targets_mm is not None:
        start, target, duration = np.asarray(t.start_mm), np.asarray(t.targets_mm), t.duration_s
    else:
        assert t.back_and_forth is not None
        start, target, duration = np.zeros(3), np.full(3, t.back_and_forth.distance_mm), t.back_and_forth.move_s
    planned = plan_move(start, target, t.profile, duration_s=duration)
    machine.limits.check_feasible(planned, machine.worst_plant(), controllers["arc"].command_limit_v)


@pytest.mark.parametrize("duration_s", [1e-200, 1e-9, 1e-3, 1e9, math.nan, math.inf])
def test_durations_outside_the_bounds_are_refused_and_the_machine_runs_on(duration_s: float) -> None:
    machine = machine_on()
    here = tuple(machine.measured_mm)
    # The loop answers either refusal as 422 (CommandRefused carries it, ParameterError is mapped).
    with pytest.raises((CommandRefused, ParameterError)) as refused:
        machine.handle(QueueMove(MoveRequest(1, here, "cycloidal", duration_s)))  # type: ignore[arg-type]
    assert getattr(refused.value, "status", 422) == 422 and "duration_s" in str(refused.value)
    assert not machine.queue
    rows = run(machine, 0.05)
    assert np.all(np.isfinite(cols(rows, "command_v")))


@given(
    start=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3),
    target=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3),
    duration=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
    v_max=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
    a_max=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
    j_max=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
    profile=st.sampled_from(["cycloidal", "trapezoidal", "scurve"]),
)
@settings(max_examples=500, deadline=None)
def test_the_planner_and_its_checks_refuse_or_give_finite_peaks(
    start: list[float],
    target: list[float],
    duration: float | None,
    v_max: float | None,
    a_max: float | None,
    j_max: float | None,
    profile: str,
) -> None:
    """No input makes the planner raise anything but a refusal, or accept a move with a NaN peak."""
    from arcsync_core.errors import ArcsyncError

    machine = MACHINE_FOR_PLANNING
    try:
        planned = plan_move(
            start,
            target,
            profile,  # type: ignore[arg-type]
            duration_s=duration,
            max_velocity_mm_s=v_max,
            max_acceleration_mm_s2=a_max,
            max_jerk_mm_s3=j_max,
        )
        machine.check_move(planned)
    except (ArcsyncError, CommandRefused):
        return
    peaks = np.concatenate([np.asarray(p, dtype=np.float64) for p in planned.peaks()[:2]])
    assert np.all(np.isfinite(peaks))
    x, v, a = planned.sample(np.linspace(planned.t0_s, planned.end_s, 50))
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))


MACHINE_FOR_PLANNING = machine_on()


# ---- unequal targets, disable, jog tap -------------------------------------------------------


def test_unequal_targets_run_as_well_as_equal_ones() -> None:
    results = {}
    for name, targets in (("equal", (30.0, 30.0, 30.0)), ("unequal", (40.0, 60.0, 80.0))):
        machine = machine_on(start_mm=20.0)
        move(machine, targets, 2.0)
        rows = run(machine, 2.7)
        assert machine.fault is None, machine.fault
        moving = rows[:, COL["move_id"]] >= 0
        results[name] = (
            np.max(np.abs(cols(rows, "tracking_error_mm")[moving])),
            np.max(np.abs(cols(rows, "sync_error_mm")[moving])),
        )
        assert np.allclose(cols(rows, "measured_mm")[-1], targets, atol=0.05)
    track, sync = results["unequal"]
    assert track < 0.4 and sync < 0.2, results  # the paper's spec
    assert track < 3 * results["equal"][0] + 0.02, results


def test_disable_mid_move_brakes_to_rest_with_the_axes_together() -> None:
    machine = machine_on()
    move(machine, 80.0, 2.0)
    run(machine, 0.8)  # cruising near 40 mm/s
    answer = machine.handle(Disable())
    assert answer["state"] == "disabled" and answer["braking"] is True
    assert machine.state is MachineState.DISABLED
    with pytest.raises(CommandRefused):
        machine.handle(Enable())
    rows = run(machine, 1.0)
    hal = machine.hal
    assert isinstance(hal, SimHal)
    assert hal.state is HalState.DISABLED and machine.braking is None
    assert np.all(np.abs(hal.true_velocity_mm_s) < 0.5)
    spread = np.ptp(cols(rows, "measured_mm"), axis=1)
    assert np.max(spread) < LIMITS.sync_error_trip_mm
    assert np.max(spread[-1]) < 0.1


@pytest.mark.parametrize("category", [0, 1])
def test_estop_category(category: int) -> None:
    machine = machine_on(estop_category=category)
    move(machine, 80.0, 2.0)
    run(machine, 0.8)
    speed = float(np.max(np.abs(machine.current.move.sample(machine.t_s)[1])))  # type: ignore[union-attr]
    machine.handle(Estop())
    assert machine.state is MachineState.ESTOP
    hal = machine.hal
    assert isinstance(hal, SimHal)
    rows = run(machine, 1.0)
    assert hal.state is HalState.DISABLED and machine.braking is None
    spread = float(np.max(np.ptp(cols(rows, "measured_mm"), axis=1)))
    if category == 1:
        # Stopped together at the acceleration limit: a short ramp, the axes together.
        travelled = float(np.max(np.abs(cols(rows, "measured_mm")[-1] - cols(rows, "measured_mm")[0])))
        assert travelled < speed**2 / (2 * 1500.0) + 0.2
        assert spread < 0.5 * LIMITS.sync_error_trip_mm
    else:
        assert np.all(cols(rows, "command_v") == 0.0)
    with pytest.raises(CommandRefused):
        machine.handle(Enable())


def test_a_jog_tap_moves_no_more_than_speed_times_tap_plus_braking() -> None:
    machine = machine_on(start_mm=20.0)
    start = machine.measured_mm
    speed = 50.0
    machine.handle(JogAxes(1, speed, 0.3))
    run(machine, 0.3)
    machine.handle(JogAxes(0, speed, 0.3))
    released_at = machine.measured_mm
    run(machine, 0.5)
    assert machine.jog is None and machine.state is MachineState.ENABLED
    braking_s = speed / float(np.min(LIMITS.stop_deceleration_mm_s2))
    moved = machine.measured_mm - start
    assert np.all(moved <= speed * (0.3 + braking_s) + 0.05), moved
    # Within its braking distance of where it was released.
    assert np.all(machine.measured_mm - released_at <= speed**2 / (2 * 500.0) + speed * 0.002 + 0.05)


def test_the_velocity_reported_at_rest_is_the_measured_one() -> None:
    machine = machine_on()
    move(machine, 30.0, 0.8)
    run(machine, 0.5)
    machine.handle(Estop())
    rows = run(machine, 1.5)
    assert np.all(np.abs(cols(rows, "velocity_mm_s")[-200:]) < 1.0)


# ---- trips -------------------------------------------------------------------------------


def _assert_tripped(machine: Machine, code: str) -> None:
    rows = run(machine, 0.01)
    assert machine.state is MachineState.FAULT and machine.fault is not None
    assert machine.fault["code"] == code, machine.fault
    assert machine.hal.state is HalState.DISABLED
    assert np.all(cols(rows, "command_v") == 0.0)
    assert any(e["type"] == "trip" and e["code"] == code for e in machine.events)
    with pytest.raises(CommandRefused):
        machine.handle(Enable())
    with pytest.raises(CommandRefused):
        move(machine, 10.0, 1.0)
    machine.handle(Reset())
    assert machine.state is MachineState.DISABLED


def test_soft_limit_trip_on_the_measured_position() -> None:
    machine = machine_on(start_mm=104.9, soft_limit_margin_mm=np.full(3, 0.1))
    run(machine, 0.05)
    machine.hal.inject("encoder_jump", 2, 0.3)  # type: ignore[attr-defined]
    machine.cycle()
    assert machine.fault is not None and "beyond its soft limits" in machine.fault["message"]
    _assert_tripped(machine, "soft_limit")


def test_overspeed_trip() -> None:
    machine = machine_on()
    move(machine, 30.0, 1.0)
    run(machine, 0.4)  # near 50 mm/s
    # As if the axis ran away: the speed limit drops under the speed it moves at.
    machine.limits = dataclasses.replace(
        machine.limits, max_velocity_mm_s=np.full(3, 20.0), overspeed_margin_mm_s=np.array([5.0, 500.0, 500.0])
    )
    machine.cycle()
    assert machine.fault is not None and machine.fault["axis"] == 0
    _assert_tripped(machine, "overspeed")


def test_nan_in_the_estimates_trips() -> None:
    machine = machine_on()
    move(machine, 30.0, 1.0)
    run(machine, 0.2)
    state = machine.controller_state
    assert isinstance(state, AdaptiveState)
    broken = state.estimates.copy()
    broken[0, 1, 2] = math.nan
    machine.controller_state = AdaptiveState(broken)
    machine.cycle()
    assert machine.fault is not None and "not finite" in machine.fault["message"]
    _assert_tripped(machine, "nan")


def test_nan_in_the_command_trips() -> None:
    machine = machine_on()
    machine.handle(Disable())
    machine.handle(SetController("pid"))
    machine.handle(Enable())
    run(machine, 0.02)
    state = machine.controller_state
    assert isinstance(state, PidState)
    machine.controller_state = dataclasses.replace(state, integral_mm_s=np.full_like(state.integral_mm_s, math.nan))
    machine.cycle()
    assert machine.fault is not None and "command is not finite" in machine.fault["message"]
    _assert_tripped(machine, "nan")


def test_an_exception_in_a_period_fails_safe() -> None:
    """What the loop does with an exception: the machine's fail_safe zeroes, disables, latches."""
    machine = machine_on()
    move(machine, 30.0, 1.0)
    run(machine, 0.3)
    machine.hal.inject("software_error")  # type: ignore[attr-defined]
    with pytest.raises(RuntimeError):
        machine.cycle()
    machine.fail_safe("loop_error", "the loop's period raised RuntimeError", "Traceback ...")
    event = [e for e in machine.events if e["type"] == "trip"][-1]
    assert event["code"] == "loop_error" and event["detail"] == "Traceback ..."
    assert machine.current is None and not machine.queue
    _assert_tripped(machine, "loop_error")


def test_row_vector_matches_the_columns() -> None:
    machine = machine_on()
    row = machine.cycle()
    assert np.array_equal(row_vector(row, "measured_mm"), cols(row[None, :], "measured_mm")[0])


# ---- a move planned once -----------------------------------------------------------------


def _queue(
    machine: Machine,
    move_id: int,
    target: float | tuple[float, float, float],
    duration_s: float,
    profile: str = "cycloidal",
) -> int:
    targets = (float(target),) * 3 if isinstance(target, float) else target
    machine.handle(QueueMove(MoveRequest(move_id, targets, profile, duration_s)))  # type: ignore[arg-type]
    return move_id


def _events_of(machine: Machine, move_id: int) -> list[str]:
    return [e["state"] for e in machine.events if e.get("type") == "move" and e.get("id") == move_id]


def test_a_queued_move_runs_exactly_as_planned_from_where_the_queue_ended() -> None:
    """Planned once at queueing (at t0 = 0) and shifted in time at its start: the reference is
    the move planned from the previous move's end at the instant it starts, sample for sample."""
    machine = machine_on()
    start = machine.queue_end_mm()
    first = _queue(machine, 1, 20.0, 1.0)
    second = _queue(machine, 2, (40.0, 10.0, 30.0), 1.2, "scurve")
    rows = run(machine, 3.5)
    ids = rows[:, COL["move_id"]]
    for move_id, frm, to, duration, profile in (
        (first, start, (20.0,) * 3, 1.0, "cycloidal"),
        (second, np.full(3, 20.0), (40.0, 10.0, 30.0), 1.2, "scurve"),
    ):
        running = rows[ids == move_id]
        t0 = running[0, COL["t_s"]]
        planned = plan_move(frm, to, profile, duration_s=duration, t0_s=t0)  # type: ignore[arg-type]
        t = running[:, COL["t_s"]]
        during = t < planned.end_s
        x, _, _ = planned.sample(t[during])
        np.testing.assert_array_equal(cols(running[during], "desired_mm"), x)
    assert _events_of(machine, second)[-1] == "done"


def test_cancelling_a_move_between_two_replans_the_one_behind_it_from_its_new_start() -> None:
    machine = machine_on()
    first = _queue(machine, 1, 20.0, 1.0)
    middle = _queue(machine, 2, 60.0, 1.5)
    last = _queue(machine, 3, 30.0, 1.0)
    machine.handle(CancelMove(middle))
    assert [q.id for q in machine.queue] == [first, last]
    np.testing.assert_array_equal(machine.queue[1].plan.start_mm, np.full(3, 20.0))
    rows = run(machine, 3.5)
    assert _events_of(machine, last) == ["queued", "running", "done"]
    running = rows[rows[:, COL["move_id"]] == last]
    assert np.all(cols(running, "desired_mm") <= 30.0 + 1e-9)  # from 20 mm up to 30 mm, never via 60 mm


def test_a_move_that_no_longer_passes_once_its_predecessor_is_cancelled_fails_at_the_cancel() -> None:
    """A duration that is fine for 5 mm is too short from 100 mm back: it fails when the cancel
    makes it so, with the limit check's message, not later when it would have started."""
    machine = machine_on()
    first = _queue(machine, 1, 100.0, 3.0, "trapezoidal")
    short = _queue(machine, 2, 95.0, 0.3, "trapezoidal")
    machine.handle(CancelMove(first))
    assert not machine.queue
    failed = [e for e in machine.events if e.get("id") == short and e["state"] == "failed"]
    assert failed and "duration_s: 0.3 s" in failed[0]["reason"]
