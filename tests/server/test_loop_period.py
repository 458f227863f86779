"""The loop period's fast paths: the float screens decide as the numpy interlocks do, the trace row
written from floats is the row ``trace_row`` builds, and a rehearsed period changes nothing."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from server.config import build
from server.hal.sim import SimHal
from server.machine.commands import Enable, Estop, InjectFault, QueueMove, Reset, Stop
from server.machine.interlocks import check_reference, check_tracking, reference_passes, tracking_passes
from server.machine.machine import Machine
from server.machine.moves import MoveRequest
from server.machine.rehearsal import Rehearsal
from server.machine.safety import safety_limits
from server.machine.trace import N_COLUMNS, MachineState, trace_row, write_trace_floats
from tests.paths import REFERENCE

CFG, SCENARIO, CONTROLLERS = build(REFERENCE)
LIMITS = safety_limits(CFG)
BOUNDS = LIMITS.bounds

# Values around every bound the checks compare against (just inside, on, just outside), and the
# ones that must trip (NaN, infinities).
_EDGES = sorted(
    {
        v
        for b in (
            *BOUNDS.reference_low_mm,
            *BOUNDS.reference_high_mm,
            *BOUNDS.measured_low_mm,
            *BOUNDS.measured_high_mm,
            *BOUNDS.rest_mm,
            *BOUNDS.speed_limit_mm_s,
            BOUNDS.sync_trip_mm,
            *(r + s for r, s in zip(BOUNDS.rest_mm, BOUNDS.span_mm, strict=True)),
        )
        for v in (b, -b, float(np.nextafter(b, np.inf)), float(np.nextafter(b, -np.inf)))
    }
)
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-500.0, 500.0),
    st.sampled_from([*_EDGES, 0.0, float("nan"), float("inf"), -float("inf")]),
)
TRIPLES = st.lists(VALUES, min_size=3, max_size=3)


@settings(max_examples=400, deadline=None)
@given(TRIPLES)
def test_the_reference_screen_passes_exactly_when_check_reference_does(desired: list[float]) -> None:
    assert reference_passes(BOUNDS, desired) is (check_reference(LIMITS, np.array(desired)) is None)


@settings(max_examples=600, deadline=None)
@given(TRIPLES, TRIPLES, TRIPLES, TRIPLES, TRIPLES)
def test_the_tracking_screen_passes_exactly_when_check_tracking_does(
    tracking: list[float],
    sync: list[float],
    desired_velocity: list[float],
    measured: list[float],
    velocity: list[float],
) -> None:
    with np.errstate(all="ignore"):
        tripped = check_tracking(
            LIMITS,
            np.array(tracking),
            np.array(sync),
            np.array(desired_velocity),
            np.array(measured),
            np.array(velocity),
        )
    passes = tracking_passes(BOUNDS, tracking, sync, desired_velocity, measured, velocity)
    assert passes is (tripped is None)


def test_a_zero_full_speed_leaves_every_period_to_the_numpy_checks() -> None:
    limits = dataclasses.replace(LIMITS, full_speed_mm_s=np.zeros(3))
    zeros = [0.0, 0.0, 0.0]
    assert not limits.bounds.screens
    assert not tracking_passes(limits.bounds, zeros, zeros, zeros, zeros, zeros)


def test_the_row_written_from_floats_is_the_row_trace_row_builds() -> None:
    rng = np.random.default_rng(3)
    vectors = rng.normal(size=(6, 3))
    estimates = rng.normal(size=(3, 3))
    for theta in (estimates, None):
        expected = trace_row(17, 0.017, MachineState.MOVING, 4, *vectors, theta)
        row = np.full(N_COLUMNS, 123.0)
        write_trace_floats(row, 17, 0.017, MachineState.MOVING, 4, vectors.reshape(-1).tolist(), theta)
        assert np.array_equal(row, expected, equal_nan=True)


def _machine() -> Machine:
    hal = SimHal.from_seed(SCENARIO.plant, SCENARIO.sample_period_s, 0, trial=0, start_mm=np.zeros(3))
    return Machine(
        hal, CONTROLLERS, CFG.loop.controller, SCENARIO.estimator, LIMITS, SCENARIO.sample_period_s, CFG.loop.settle_s
    )


def _script(machine: Machine, rehearsal: Rehearsal | None) -> tuple[np.ndarray, list[Any]]:
    """Moves, a stop, an e-stop that brakes, an encoder jump that trips, and a reset, period by period."""
    commands = {
        3: [Enable()],
        5: [QueueMove(MoveRequest(1, (30.0, 30.0, 30.0), duration_s=1.0))],
        6: [QueueMove(MoveRequest(2, (0.0, 10.0, 20.0), duration_s=0.8))],
        1300: [Stop()],
        1900: [QueueMove(MoveRequest(3, (10.0, 10.0, 10.0), duration_s=1.0))],
        2200: [Estop()],
        2800: [Reset()],
        2810: [Enable()],
        2820: [QueueMove(MoveRequest(4, (20.0, 20.0, 20.0), duration_s=1.0))],
        3000: [InjectFault("encoder_jump", 1, 3.0)],
    }
    rows, log = [], []
    for tick in range(3300):
        for command in commands.get(tick, []):
            log.append(machine.handle(command))
        if rehearsal is not None:
            rehearsal.run(machine)
        rows.append(machine.cycle())
        log.extend(machine.events)
        machine.events = []
    return np.array(rows), log


def test_a_rehearsed_machine_runs_exactly_as_one_that_is_not() -> None:
    plain_rows, plain_log = _script(_machine(), None)
    rehearsed_rows, rehearsed_log = _script(_machine(), Rehearsal())
    states = {MachineState(s) for s in ("moving", "enabled", "estop", "fault")}
    assert {e["to"] for e in plain_log if e.get("type") == "state"} >= {s.value for s in states}  # all of it ran
    assert any(e.get("type") == "trip" and e["code"] == "following_error" for e in plain_log)
    assert np.array_equal(rehearsed_rows, plain_rows, equal_nan=True)
    assert rehearsed_log == plain_log
