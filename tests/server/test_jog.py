"""Jog: hold-to-move of all three axes together, with a dead-man timeout and soft limits.

The machine is driven cycle by cycle on the sim HAL of the reference config (no process, no
clock), as the loop would drive it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from arcsync_core.trajectory import jog_step
from server.loop.build import build_machine
from server.machine.commands import Enable, Estop, JogAxes, QueueMove
from server.machine.machine import Machine
from server.machine.moves import MoveRequest
from server.machine.refusal import CommandRefused
from server.machine.trace import COL, MachineState
from tests.paths import REFERENCE

REF = REFERENCE


def enabled_machine() -> Machine:
    machine, _cfg = build_machine(str(REF))
    for _ in range(5):
        machine.cycle()
    machine.handle(Enable())
    return machine


def measured(row: np.ndarray) -> np.ndarray:
    return row[COL["measured_mm_0"] : COL["measured_mm_0"] + 3]


def hold(
    machine: Machine,
    direction: int,
    seconds: float,
    *,
    speed: float = 10.0,
    renew_every_s: float = 0.1,
    hold_s: float = 0.3,
) -> list[np.ndarray]:
    """Renew the jog every ``renew_every_s`` for ``seconds``, as a held button does; the rows."""
    rows = []
    every = round(renew_every_s / machine.dt_s)
    for k in range(round(seconds / machine.dt_s)):
        if k % every == 0:
            machine.handle(JogAxes(direction, speed, hold_s))
        rows.append(machine.cycle())
    return rows


def run(machine: Machine, seconds: float) -> list[np.ndarray]:
    return [machine.cycle() for _ in range(round(seconds / machine.dt_s))]


def test_held_jog_moves_all_axes_together_at_the_jog_speed() -> None:
    machine = enabled_machine()
    start = measured(machine.cycle()).copy()
    rows = hold(machine, +1, 1.0, speed=10.0)
    assert machine.state is MachineState.MOVING
    moved = measured(rows[-1]) - start
    # 1 s at 10 mm/s after a 20 ms ramp (500 mm/s²): about 9.9 mm on every axis.
    assert np.all(moved > 9.0) and np.all(moved < 10.5), moved
    sync = np.array([r[COL["sync_error_mm_0"] : COL["sync_error_mm_0"] + 3] for r in rows])
    assert np.max(np.abs(sync)) < 0.05


def test_the_jog_stops_by_itself_when_the_renewals_stop() -> None:
    machine = enabled_machine()
    hold(machine, +1, 0.5)
    # No renewal from here on: within the dead-man interval plus the ramp the jog is over.
    rows = run(machine, 0.3 + 0.1)
    assert machine.state is MachineState.ENABLED and machine.jog is None
    before = measured(rows[-1]).copy()
    after = measured(run(machine, 0.5)[-1])
    assert np.all(np.abs(after - before) < 0.05)  # holding, not drifting on


def test_release_stops_at_once_under_control() -> None:
    machine = enabled_machine()
    hold(machine, -1, 0.3)
    machine.handle(JogAxes(0, 10.0, 0.3))
    run(machine, 0.05)  # 10 mm/s at 500 mm/s² is a 20 ms ramp
    assert machine.jog is None and machine.state is MachineState.ENABLED


def test_a_jog_never_leaves_the_soft_limits() -> None:
    machine = enabled_machine()
    lower = machine.limits.soft_min_mm
    rows = hold(machine, -1, 1.5, speed=20.0)  # from 0 mm the -5 mm limit is reached after 0.25 s
    desired = np.array([r[COL["desired_mm_0"] : COL["desired_mm_0"] + 3] for r in rows])
    assert np.all(desired >= lower - 1e-9)
    assert np.all(desired[-1] < lower + 0.2)  # it went all the way there, and stopped
    assert machine.jog is not None and machine.jog.velocity_mm_s == 0.0


def test_jog_is_refused_unless_enabled_at_standstill_and_moves_are_refused_while_jogging(reference_path: Path) -> None:
    machine, _cfg = build_machine(str(reference_path))
    machine.cycle()
    with pytest.raises(CommandRefused, match="jog: the machine is disabled"):
        machine.handle(JogAxes(1, 5.0, 0.3))
    assert machine.jog is None
    machine.handle(Enable())
    machine.handle(JogAxes(1, 5.0, 0.3))
    with pytest.raises(CommandRefused, match="jogging"):
        machine.handle(QueueMove(MoveRequest(1, (10.0, 10.0, 10.0), "cycloidal", 1.0)))
    assert not machine.queue


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        ({"direction": 2, "speed_mm_s": 5.0, "hold_s": 0.3}, "direction: 2"),
        ({"direction": 1, "speed_mm_s": float("nan"), "hold_s": 0.3}, "speed_mm_s: nan"),
        ({"direction": 1, "speed_mm_s": 500.0, "hold_s": 0.3}, r"speed_mm_s: 500.0 must be in \(0, 50\]"),
        ({"direction": 1, "speed_mm_s": 5.0, "hold_s": float("inf")}, "hold_s: inf"),
    ],
)
def test_bad_jog_arguments_are_refused_and_start_nothing(args: dict[str, float], pattern: str) -> None:
    machine = enabled_machine()
    with pytest.raises(CommandRefused, match=pattern):
        machine.handle(JogAxes(int(args["direction"]), args["speed_mm_s"], args["hold_s"]))
    assert machine.jog is None and machine.state is MachineState.ENABLED


def test_estop_during_a_jog_ends_it_and_latches() -> None:
    machine = enabled_machine()
    hold(machine, +1, 0.2)
    machine.handle(Estop())
    assert machine.jog is None and machine.state is MachineState.ESTOP
    # Category 1 (the reference config's): a controlled stop, bounded in time, then no torque.
    assert machine.braking is not None
    rows = run(machine, machine.limits.brake_timeout_s + 0.01)
    assert machine.braking is None
    assert np.all(rows[-1][COL["command_v_0"] : COL["command_v_0"] + 3] == 0.0)
    with pytest.raises(CommandRefused):
        machine.handle(JogAxes(1, 5.0, 0.3))


def test_jog_step_reverses_through_rest_and_respects_the_acceleration() -> None:
    lo, hi = np.full(3, -100.0), np.full(3, 100.0)
    x, v = np.zeros(3), 10.0
    velocities = []
    for _ in range(100):
        x, v, a = jog_step(x, v, -10.0, 500.0, 1e-3, lo, hi)
        assert abs(a) <= 500.0 + 1e-9
        velocities.append(v)
    assert velocities[-1] == -10.0
    assert 0.0 in velocities  # it passed through rest on its way to the other direction


@pytest.mark.parametrize("speed_mm_s", [1.9, 10.0, 43.6, 50.0])
@pytest.mark.parametrize("room_mm", [0.3, 2.0, 9.8])
def test_a_jog_toward_a_limit_can_stop_inside_it_at_every_sample(speed_mm_s: float, room_mm: float) -> None:
    """At every sample the jog could still stop inside the limit at its own acceleration, so any stop
    (which decelerates at least as hard) ends inside.  Before, a jog still accelerating toward the
    limit passed its braking point, reached the limit moving, and a disable there ran past it."""
    accel, dt = 500.0, 1e-3
    lo, hi = np.full(3, -5.0), np.full(3, 105.0)
    x, v = np.full(3, 105.0 - room_mm), 0.0
    for _ in range(int((room_mm / speed_mm_s + 1.0) / dt)):
        x, v, _ = jog_step(x, v, speed_mm_s, accel, dt, lo, hi)
        room = float(np.min(hi - x))
        assert room >= 0.0
        assert v * v / (2.0 * accel) <= room + 1e-12, (x, v)
    assert v == 0.0 and float(np.min(hi - x)) < 0.1  # it came to rest close to the limit
