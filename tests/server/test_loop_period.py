"""The loop period's compiled path: its screens decide as the numpy interlocks do, its errors, peak
and trace row are numpy's and ``trace_row``'s, and a rehearsed period changes nothing."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from arcsync_core.controllers import sync_error
from arcsync_core.kernel.period_kernel import (
    COMMAND_NOT_FINITE,
    ESTIMATES_NOT_FINITE,
    PASSES,
    REFERENCE_OUTSIDE,
    TRACKING_OUTSIDE,
    screen_period,
    write_vectors,
)
from server.config.building import build
from server.hal.sim import SimHal
from server.machine.commands import Enable, Estop, InjectFault, QueueMove, Reset, Stop
from server.machine.interlocks import check_reference, check_tracking
from server.machine.machine import Machine
from server.machine.moves import MoveRequest
from server.machine.rehearsal import Rehearsal
from server.machine.safety import PeriodBounds, safety_limits
from server.machine.trace import ESTIMATES_AT, N_COLUMNS, VECTORS_AT, MachineState, trace_row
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


_CLEAN = np.zeros((1, 3))
_ESTIMATES = np.full((1, 3, 3), 0.5)


def _screen(
    desired: list[float],
    measured: list[float],
    desired_velocity: list[float] | None = None,
    velocity: list[float] | None = None,
    *,
    command: np.ndarray = _CLEAN,
    estimates: np.ndarray = _ESTIMATES,
    check_estimates: bool = True,
    bounds: PeriodBounds = BOUNDS,
    peak: np.ndarray | None = None,
) -> tuple[int, np.ndarray, np.ndarray]:
    """:func:`screen_period` on these values: (verdict, errors (2, 1, 3), row)."""
    errors = np.full((2, 1, 3), 123.0)
    row = np.full(N_COLUMNS, 123.0)
    zeros = [0.0, 0.0, 0.0]
    verdict = screen_period(
        np.array(desired),
        np.array(desired_velocity or zeros),
        np.array([measured]),
        np.array([velocity or zeros]),
        command,
        estimates,
        check_estimates,
        bounds.packed,
        bounds.screens,
        np.zeros(3) if peak is None else peak,
        errors,
        row,
        VECTORS_AT,
        ESTIMATES_AT,
    )
    return verdict, errors, row


@settings(max_examples=400, deadline=None)
@given(TRIPLES)
def test_the_reference_screen_refuses_exactly_what_check_reference_does(desired: list[float]) -> None:
    verdict, _, _ = _screen(desired, [0.0, 0.0, 0.0])
    assert verdict != REFERENCE_OUTSIDE or check_reference(LIMITS, np.array(desired)) is not None
    assert verdict == REFERENCE_OUTSIDE or check_reference(LIMITS, np.array(desired)) is None


# References inside the soft limits, so that the tracking screens are reached.
INSIDE = st.lists(
    st.floats(float(np.max(LIMITS.soft_min_mm)), float(np.min(LIMITS.soft_max_mm))), min_size=3, max_size=3
)


@settings(max_examples=600, deadline=None)
@given(INSIDE, TRIPLES, TRIPLES, TRIPLES)
def test_the_tracking_screen_refuses_exactly_what_check_tracking_does(
    desired: list[float],
    offset: list[float],
    desired_velocity: list[float],
    velocity: list[float],
) -> None:
    with np.errstate(all="ignore"):
        measured = (np.array(desired) - np.array(offset)).tolist()  # tracking errors near the edges
        tracking = np.array(desired) - np.array([measured])
        tripped = check_tracking(
            LIMITS,
            tracking[0],
            sync_error(tracking)[0],
            np.array(desired_velocity),
            np.array(measured),
            np.array(velocity),
        )
    verdict, _, _ = _screen(desired, measured, desired_velocity, velocity)
    assert verdict in (PASSES, TRACKING_OUTSIDE)
    assert (verdict == PASSES) is (tripped is None)


@settings(max_examples=200, deadline=None)
@given(TRIPLES, TRIPLES)
def test_the_screen_errors_and_peak_are_numpys(desired: list[float], measured: list[float]) -> None:
    peak = np.array([0.01, 5.0, 0.0])
    before = peak.copy()
    verdict, errors, _ = _screen(desired, measured, peak=peak)
    with np.errstate(all="ignore"):
        tracking = np.array(desired) - np.array([measured])
        assert np.array_equal(errors[0], tracking, equal_nan=True)
        assert np.array_equal(errors[1], sync_error(tracking), equal_nan=True)
        widened = np.maximum(before, np.abs(tracking[0]))
    # The peak counts a period whose reference passed, and only then.
    assert np.array_equal(peak, before if verdict == REFERENCE_OUTSIDE else widened, equal_nan=True)


def test_a_command_or_estimate_that_is_not_finite_fails_the_screen_first() -> None:
    outside = [1e9, 0.0, 0.0]  # the reference screen would fail too: the finiteness comes first
    for bad in (math.nan, math.inf, -math.inf):
        command = np.array([[0.0, bad, 0.0]])
        assert _screen(outside, [0.0, 0.0, 0.0], command=command)[0] == COMMAND_NOT_FINITE
        estimates = np.full((1, 3, 3), 0.5)
        estimates[0, 2, 1] = bad
        assert _screen(outside, [0.0, 0.0, 0.0], estimates=estimates)[0] == ESTIMATES_NOT_FINITE
        # Without an adaptive controller the row's NaN estimates are not screened.
        assert _screen(outside, [0.0, 0.0, 0.0], estimates=estimates, check_estimates=False)[0] == REFERENCE_OUTSIDE


def test_a_zero_full_speed_leaves_every_period_to_the_numpy_checks() -> None:
    limits = dataclasses.replace(LIMITS, full_speed_mm_s=np.zeros(3))
    zeros = [0.0, 0.0, 0.0]
    assert not limits.bounds.screens
    assert _screen(zeros, zeros, bounds=limits.bounds)[0] == TRACKING_OUTSIDE


def test_the_row_the_screen_writes_is_the_row_trace_row_builds() -> None:
    rng = np.random.default_rng(3)
    desired, measured, velocity, command = rng.normal(size=(4, 3))
    estimates = rng.normal(size=(3, 3))
    tracking = desired - measured[None, :]

    def built(with_estimates: np.ndarray | None) -> np.ndarray:
        """trace_row's row of these vectors (the columns compared are the vectors only)."""
        return trace_row(
            17,
            0.017,
            MachineState.MOVING,
            4,
            desired,
            measured,
            velocity,
            tracking[0],
            sync_error(tracking)[0],
            command,
            with_estimates,
        )

    expected = built(estimates)
    _, _, row = _screen(
        desired.tolist(),
        measured.tolist(),
        None,
        velocity.tolist(),
        command=command[None, :],
        estimates=estimates[None],
    )
    assert np.array_equal(row[VECTORS_AT:], expected[VECTORS_AT:])
    # Not armed, the machine writes the same columns with write_vectors, NaN estimates for none.
    row = np.full(N_COLUMNS, 123.0)
    errors = np.stack([tracking, sync_error(tracking)])
    write_vectors(
        row,
        VECTORS_AT,
        desired,
        measured[None],
        velocity[None],
        errors,
        command[None],
        np.full((1, 3, 3), np.nan),
        ESTIMATES_AT,
    )
    expected = built(None)
    assert np.array_equal(row[VECTORS_AT:], expected[VECTORS_AT:], equal_nan=True)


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
            # Every stage rehearsed: a rehearsal that raised would warm nothing, silently.
            assert rehearsal.run(machine), f"the rehearsal before period {tick} did not run through"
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
