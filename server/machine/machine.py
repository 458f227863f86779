"""The machine: state machine, move queue and safety interlocks, advanced one period at a time.

This is the logic of the control loop with no clock and no process around it: the loop process
calls :meth:`Machine.handle` for each pending command (so commands apply only at cycle
boundaries) and then :meth:`Machine.cycle` once per period.  Tests drive it directly.

States: ``disabled`` → ``enabled`` (holding position) → ``moving`` → ``enabled``; ``fault`` and
``estop`` latch and need ``reset`` (→ ``disabled``).  While not enabled the reference tracks the
measured position, so enabling is bumpless.  Every trip zeroes the command, disables the HAL,
aborts the running move and clears the queue.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import (
    AdaptiveController,
    AdaptiveState,
    AnyController,
    ControllerKind,
    ControllerState,
    Measurement,
    Reference,
    sync_error,
)
from arcsync_core.errors import ParameterError
from arcsync_core.estimators import EstimatorState, VelocityEstimator
from arcsync_core.feasibility import WorstPlant, worst_plant
from arcsync_core.identification import ExcitationMove
from arcsync_core.metrics import MetricsAccumulator
from arcsync_core.trajectory import Move, StopRamp, jog_step
from server.hal.base import Hal, HalFault
from server.machine.gains import gain_names, gains_of
from server.machine.moves import AnyRequest, ExcitationRequest, MoveRequest
from server.machine.refusal import CommandRefused, Reason
from server.machine.safety import SafetyLimits
from server.machine.trace import COL, N_COLUMNS, STATE_CODES, MachineState

FloatArray = NDArray[np.float64]

STATUS_QUEUE_IDS = 1000
"""How many queued move ids the status lists (``queue_length`` counts them all): 10,000 ids would
not fit the loop's 64 KB status snapshot."""


@dataclass
class ActiveMove:
    """A move that has started: its plan, its metrics so far, and whether it is still recording."""

    request: AnyRequest
    move: Move | ExcitationMove | StopRamp
    started_tick: int
    metrics: MetricsAccumulator
    box: tuple[FloatArray, FloatArray] | None
    trajectory_done: bool = False
    settle_until_s: float = math.inf
    last_tracking: FloatArray = field(default_factory=lambda: np.zeros((1, 3)))
    last_sync: FloatArray = field(default_factory=lambda: np.zeros((1, 3)))


@dataclass
class Jog:
    """A hold-to-move jog of all three axes together (they must stay synchronised).

    It runs while the operator keeps renewing it: each renewal sets ``until_tick`` one dead-man
    interval ahead, and once that passes the jog ramps to rest by itself (a dropped connection
    stops sending renewals).
    """

    direction: int
    speed_mm_s: float
    until_tick: int
    position_mm: FloatArray
    velocity_mm_s: float = 0.0


@dataclass
class Braking:
    """A controlled stop that ends with the torque removed: disable while moving, and e-stop of
    category 1 (IEC 60204-1: a controlled stop, then power removed).

    The machine is already in ``then`` (disabled or estop: motion is refused from the first
    instant); the loop keeps closing the loop on ``ramp`` until it ends, or until
    ``deadline_tick`` whatever happens, and then disables the HAL.
    """

    ramp: StopRamp
    then: MachineState
    deadline_tick: int
    reason: str


MAX_JOG_SPEED_MM_S = 50.0
"""Jog speed bound [mm/s]: jogging is for setting up, not for production moves."""
MAX_JOG_HOLD_S = 2.0
"""Longest dead-man interval one renewal may ask for [s]."""

Event = dict[str, Any]


class Machine:
    """One set of three axes under closed-loop control; see the module docstring."""

    def __init__(
        self,
        hal: Hal,
        controllers: dict[ControllerKind, AnyController],
        active: ControllerKind,
        estimator: VelocityEstimator,
        limits: SafetyLimits,
        sample_period_s: float,
        settle_s: float = 0.6,
    ) -> None:
        self.hal = hal
        self.controllers = dict(controllers)
        self.kind: ControllerKind = active
        self.estimator = estimator
        self.limits = limits
        self.dt_s = sample_period_s
        self.settle_s = settle_s
        self.tick = 0
        self.state = MachineState.DISABLED
        self.fault: dict[str, Any] | None = None
        self.queue: deque[AnyRequest] = deque()
        self.current: ActiveMove | None = None
        self.settling: ActiveMove | None = None
        self.events: list[Event] = []
        self.peak_following_error_mm = np.zeros(3)
        self.gains_tick = 0
        self._hold_mm = np.zeros(3)
        self._measured = np.zeros((1, 3))
        self._velocity = np.zeros((1, 3))
        self._est_state: EstimatorState = estimator.init(np.zeros((1, 3)))
        self._ctrl_state: ControllerState = self.controller.init(np.zeros((1, 3)))
        self._last_command = np.zeros((1, 3))
        self._stop_pending = False
        self.jog: Jog | None = None
        self.braking: Braking | None = None
        self._needs_position = True
        self.hal_time_s = 0.0
        """Time spent inside the HAL's read and write in the last cycle [s]: with the sim HAL that is
        the simulated plant, which a real drive computes itself, so the loop reports it apart from
        the controller's own compute."""
        self.step_time_s = 0.0
        """Time of the velocity estimate and the controller step in the last cycle [s] (0 when not armed)."""
        self.command_lag_s = hal.command_lag_cycles * sample_period_s
        """How much later than on the sim HAL a command takes effect [s]: a CANopen drive applies a
        synchronous RPDO at the next SYNC, one period on.  The controller is then given the
        measurement and the reference predicted that far ahead, so its command fits the instant it acts."""

    # ---- properties -------------------------------------------------------------------
    @property
    def controller(self) -> AnyController:
        return self.controllers[self.kind]

    @property
    def armed(self) -> bool:
        """Whether the loop closes on a reference now (enabled, moving, or braking to rest)."""
        return self.state in (MachineState.ENABLED, MachineState.MOVING) or self.braking is not None

    @property
    def measured_mm(self) -> FloatArray:
        """The last measured position per axis [mm], shape (3,) (a copy)."""
        measured: FloatArray = self._measured[0].copy()
        return measured

    @property
    def t_s(self) -> float:
        return self.tick * self.dt_s

    @property
    def standstill(self) -> bool:
        return self.state is not MachineState.MOVING and self.current is None and self.braking is None

    @property
    def identifying(self) -> int | None:
        """Id of the identification excitation queued, running or settling (None: none).

        Only the first two queued requests are looked at: an excitation is queued (behind at most
        its positioning move) only on an empty queue, and nothing is queued behind it, so a
        10,000-move queue costs nothing here (this runs at every status publish)."""
        for request in itertools.islice(self.queue, 2):
            if isinstance(request, ExcitationRequest):
                return request.id
        for active in (self.current, self.settling):
            if active is not None and isinstance(active.request, ExcitationRequest):
                return active.request.id
        return None

    def queue_end_mm(self) -> FloatArray:
        """Where the last queued (or the running) move ends: the start of a move queued now."""
        if self.queue:
            return np.asarray(self.queue[-1].targets_mm, dtype=np.float64)
        if self.current is not None:
            return np.asarray(self.current.move.target_mm, dtype=np.float64)
        return self._hold_mm.copy()

    # ---- commands (between cycles) ----------------------------------------------------
    def handle(self, op: str, args: dict[str, Any]) -> dict[str, Any]:
        """Apply one command at this cycle boundary; returns the result or raises CommandRefused."""
        handler = getattr(self, f"_op_{op}", None)
        if handler is None:
            raise CommandRefused(f"op: unknown command {op!r}", Reason.INVALID)
        result: dict[str, Any] = handler(**args)
        result.setdefault("tick", self.tick)
        return result

    def _set_state(self, new: MachineState, reason: str) -> None:
        if new is not self.state:
            self.events.append(
                {"type": "state", "from": self.state.value, "to": new.value, "tick": self.tick, "reason": reason}
            )
            self.state = new

    def _op_enable(self) -> dict[str, Any]:
        if self.state is not MachineState.DISABLED:
            raise CommandRefused(
                f"enable: the machine is {self.state.value}; enable needs disabled"
                + (" (reset first)" if self.state in (MachineState.FAULT, MachineState.ESTOP) else "")
            )
        if self.braking is not None:
            raise CommandRefused("enable: the axes are still braking to rest; enable once they stand")
        axis = self.limits.inside_soft_limits(self._measured[0], self.limits.soft_limit_margin_mm)
        if axis is not None:
            raise CommandRefused(
                f"enable: axis {axis} stands at {self._measured[0, axis]:.4g} mm, outside its soft limits "
                f"[{self.limits.soft_min_mm[axis]:g}, {self.limits.soft_max_mm[axis]:g}] mm by more than "
                f"{self.limits.soft_limit_margin_mm[axis]:g} mm; bring it inside by hand first"
            )
        try:
            self.hal.enable()
        except HalFault as exc:
            self._trip(exc.code, exc.message, exc.axis)
            raise CommandRefused(f"enable: the drive refused: {exc.message}") from None
        self._rearm()
        self._set_state(MachineState.ENABLED, "enable")
        return {"state": self.state.value}

    def _rearm(self) -> None:
        # Bumpless: start holding exactly where the axes are, with fresh controller memory.
        # The velocity estimator runs in every state (velocities are reported at rest too), so it
        # already knows how the axes move.  An axis that stands just past a soft limit (within
        # the margin: enable refuses more) is held at the limit, so the reference never leaves it.
        self._hold_mm = np.clip(self._measured[0], self.limits.soft_min_mm, self.limits.soft_max_mm)
        self._ctrl_state = self.controller.init(self._measured)

    def _op_disable(self) -> dict[str, Any]:
        """Disable; while the axes move, a controlled stop first (the move's own deceleration at
        least), then the torque goes: cutting it at speed lets the axes coast apart."""
        if self.state in (MachineState.ENABLED, MachineState.MOVING):
            self._brake(MachineState.DISABLED, "disable", self.limits.stop_deceleration(self._moving_plan()))
        return {"state": self.state.value, "braking": self.braking is not None}

    def _op_estop(self) -> dict[str, Any]:
        """E-stop: latched at once.  Category 0 removes torque now; category 1 first stops all
        axes together at the acceleration limit (bounded by ``brake_timeout_s``), then removes it."""
        moving = self.braking is not None or self.state in (MachineState.ENABLED, MachineState.MOVING)
        if self.limits.estop_category == 1 and moving:
            # A disable already braking hardens to the maximum deceleration and latches as an e-stop.
            self._brake(MachineState.ESTOP, "e-stop", self.limits.max_acceleration_mm_s2)
        else:
            self._stop_now(MachineState.ESTOP, "e-stop")
        return {"state": self.state.value, "braking": self.braking is not None}

    def _moving_plan(self) -> Move | ExcitationMove | StopRamp | None:
        return self.current.move if self.current is not None else None

    def _reference_now(self) -> tuple[FloatArray, FloatArray]:
        """Where the reference is and how fast it moves now [mm], [mm/s], each (3,)."""
        if self.braking is not None:
            x, v, _ = self.braking.ramp.sample(self.t_s)
            return x, v
        if self.current is not None:
            x, v, _ = self.current.move.sample(self.t_s)
            return x, v
        if self.jog is not None:
            return self.jog.position_mm.copy(), np.full(3, self.jog.velocity_mm_s)
        return self._hold_mm.copy(), np.zeros(3)

    def _brake(self, then: MachineState, reason: str, deceleration_mm_s2: FloatArray) -> None:
        """Stop under control and then remove torque; the state is ``then`` from now on."""
        x, v = self._reference_now()
        self._abort_all(reason)
        if not np.any(v != 0.0):
            self._stop_now(then, reason)
            return
        ramp = self.limits.plan_stop(x, v, deceleration_mm_s2, self.t_s)
        deadline = self.tick + max(1, math.ceil(self.limits.brake_timeout_s / self.dt_s))
        self.braking = Braking(ramp, then, deadline, reason)
        self.events.append(
            {"type": "braking", "tick": self.tick, "reason": reason, "duration_s": ramp.duration_s, "then": then.value}
        )
        self._set_state(then, reason)

    def _stop_now(self, then: MachineState, reason: str) -> None:
        """Category 0: zero command, HAL disabled at once."""
        self._abort_all(reason)
        self.braking = None
        self._last_command = np.zeros((1, 3))
        with contextlib.suppress(HalFault):
            self.hal.write(self.tick, np.zeros(3))
        self.hal.disable()
        self._set_state(then, reason)

    def _end_braking(self, why: str) -> None:
        braking = self.braking
        assert braking is not None
        self.braking = None
        self._last_command = np.zeros((1, 3))
        with contextlib.suppress(HalFault):
            self.hal.write(self.tick, np.zeros(3))
        self.hal.disable()
        self.events.append(
            {"type": "braking", "tick": self.tick, "reason": braking.reason, "ended": why, "then": braking.then.value}
        )

    def _op_reset(self) -> dict[str, Any]:
        if self.state not in (MachineState.FAULT, MachineState.ESTOP):
            raise CommandRefused(f"reset: the machine is {self.state.value}; reset clears fault or estop")
        if self.braking is not None:
            raise CommandRefused("reset: the axes are still braking to rest; reset once they stand")
        if self.hal.estop_input():
            raise CommandRefused("reset: the e-stop input is still active; release the e-stop button first")
        try:
            self.hal.reset()
        except HalFault as exc:
            raise CommandRefused(f"reset: the drive fault persists: {exc.message}") from None
        self.fault = None
        self._set_state(MachineState.DISABLED, "reset")
        return {"state": self.state.value}

    def _op_stop(self) -> dict[str, Any]:
        """Decelerate the running move under control and clear the queue (not an e-stop)."""
        for request in self.queue:
            self.events.append(
                {"type": "move", "id": request.id, "state": "aborted", "tick": self.tick, "reason": "stop"}
            )
        self.queue.clear()
        if self.jog is not None:
            self.jog.until_tick = self.tick
        if self.current is not None and not isinstance(self.current.move, StopRamp):
            x, v, _ = self.current.move.sample(self.t_s)
            ramp = self.limits.plan_stop(x, v, self.limits.stop_deceleration(self.current.move), self.t_s)
            self.events.append({"type": "move", "id": self.current.request.id, "state": "stopping", "tick": self.tick})
            self.current.move = ramp
        return {"state": self.state.value}

    def _op_queue_move(self, request: MoveRequest) -> dict[str, Any]:
        if self.state not in (MachineState.ENABLED, MachineState.MOVING):
            raise CommandRefused(f"moves: the machine is {self.state.value}; moves need enabled")
        if self.jog is not None:
            raise CommandRefused("moves: the axes are jogging; release the jog (it stops by itself) first")
        if self.identifying is not None:
            raise CommandRefused("moves: an identification is running; wait for it or stop it first")
        bound = self.limits.max_queued_moves
        if len(self.queue) >= bound:
            raise CommandRefused(
                f"moves: the queue holds {len(self.queue)} moves, its bound "
                f"loop.max_queued_moves = {bound}; wait for some to run or stop",
                Reason.CONFLICT,
            )
        # Planned now from where the queue ends, to refuse a bad move before it is queued.
        move = request.plan(self.queue_end_mm(), 0.0)
        self._check_move(move)
        self.queue.append(request)
        self.events.append({"type": "move", "id": request.id, "state": "queued", "tick": self.tick})
        return {"id": request.id, "state": "queued", "position_in_queue": len(self.queue)}

    def _check_move(self, move: Move | ExcitationMove) -> None:
        """The soft limits, the kinematic limits, the duration bounds and (for moves) whether the
        worst plant of the box in force can follow it.  An excitation is designed to that rule
        already (identify.py, on the box itself), and sampling its whole length here would cost
        the loop a period."""
        self.limits.check_move(move, self.dt_s)
        if isinstance(move, Move):
            self.limits.check_feasible(move, self.worst_plant(), self.controller.command_limit_v)

    def worst_plant(self) -> WorstPlant:
        """The worst plant believed possible (:func:`worst_plant`): the active adaptive
        controller's box and nominal estimates, or under PID those of the config's adaptive one."""
        ctrl = self.controller
        if not isinstance(ctrl, AdaptiveController):
            adaptive = [c for c in self.controllers.values() if isinstance(c, AdaptiveController)]
            if not adaptive:
                raise CommandRefused(
                    "moves: no adaptive controller is configured to give the plant's box", Reason.CONFLICT
                )
            ctrl = adaptive[-1]
        return worst_plant(ctrl.theta_max, ctrl.theta_min, ctrl.theta0, self.limits.nominal_margin)

    def max_jog_speed_mm_s(self) -> float:
        """The fastest jog [mm/s] the worst plant follows within the feed-forward budget (and
        ``MAX_JOG_SPEED_MM_S``): θ2·v + θ1·a + |d| ≤ share × limit at the jog's acceleration."""
        plant = self.worst_plant()
        accel = float(np.min(self.limits.stop_deceleration_mm_s2))
        budget = self.limits.feedforward_share * self.controller.command_limit_v
        room = budget - plant.friction_v - plant.theta1_v_s2_mm * accel
        speeds = np.where(room > 0, room / np.maximum(plant.theta2_v_s_mm, 1e-300), 0.0)
        return float(min(MAX_JOG_SPEED_MM_S, float(np.min(speeds))))

    def _op_identify(self, position: MoveRequest | None, excitation: ExcitationRequest) -> dict[str, Any]:
        """Queue an identification: a move to the excitation's start (None: already there), then
        the excitation.  Only from standstill with nothing queued, so that the trace is the
        excitation alone; both are checked before either is queued."""
        if self.state is not MachineState.ENABLED or not self.standstill or self.queue or self.jog is not None:
            doing = "jogging" if self.jog is not None else "with moves queued" if self.queue else self.state.value
            raise CommandRefused(f"identify: the machine is {doing}; identification needs enabled and at standstill")
        start = self._hold_mm.copy()
        if position is not None:
            first = position.plan(start, 0.0)
            self._check_move(first)
            start = first.target_mm
        try:
            self.limits.check_move(excitation.plan(start, 0.0))
        except ParameterError as exc:
            raise CommandRefused(str(exc), Reason.INVALID) from None
        for request in (position, excitation):
            if request is not None:
                self.queue.append(request)
                self.events.append({"type": "move", "id": request.id, "state": "queued", "tick": self.tick})
        return {"id": excitation.id, "state": "queued", "position_move": position.id if position else None}

    def _op_apply_identification(self, values: dict[str, list[list[float]]]) -> dict[str, Any]:
        """Set θ0, θmin, θmax (each (3, 3): axis × (θ1, θ2, d)) of every adaptive controller at once.

        At standstill only; each updated controller is built (and so validated) before any is
        replaced, so a refusal changes nothing.  The active adaptive controller restarts from the
        new θ0: those are its nominal values now.
        """
        if not self.standstill or self.queue or self.jog is not None:
            raise CommandRefused("apply: identification results apply at standstill (no move running or queued)")
        names = ("theta0", "theta_min", "theta_max")
        if set(values) != set(names):
            raise CommandRefused(f"apply: expected {', '.join(names)}, got {', '.join(sorted(values))}", Reason.INVALID)
        changes: dict[str, Any] = {k: np.asarray(v, dtype=np.float64) for k, v in values.items()}
        updated: dict[ControllerKind, AnyController] = {}
        for kind, ctrl in self.controllers.items():
            if isinstance(ctrl, AdaptiveController):
                try:
                    updated[kind] = dataclasses.replace(ctrl, **changes)
                except ParameterError as exc:
                    raise CommandRefused(f"apply: {kind}: {exc}", Reason.INVALID) from None
        if not updated:
            raise CommandRefused("apply: no adaptive controller is configured", Reason.CONFLICT)
        self.controllers.update(updated)
        if self.kind in updated:
            self._ctrl_state = self.controller.init(self._measured)
        self.gains_tick = self.tick
        return {
            "controllers": sorted(updated),
            "applied_tick": self.tick,
            **{name: changes[name].tolist() for name in names},
        }

    def _op_cancel_move(self, move_id: int) -> dict[str, Any]:
        for request in list(self.queue):
            if request.id == move_id:
                self.queue.remove(request)
                self.events.append(
                    {"type": "move", "id": move_id, "state": "aborted", "tick": self.tick, "reason": "cancelled"}
                )
                return {"id": move_id, "state": "aborted"}
        raise CommandRefused(f"moves/{move_id}: not queued (only a queued move can be cancelled; use stop)")

    def _op_jog(self, direction: int, speed_mm_s: float, hold_s: float) -> dict[str, Any]:
        """Start, renew or release (``direction`` 0) a jog of all axes; see :class:`Jog`."""
        if direction not in (-1, 0, 1):
            raise CommandRefused(f"direction: {direction} must be -1, 0 or 1", Reason.INVALID)
        if not (math.isfinite(speed_mm_s) and 0.0 < speed_mm_s <= MAX_JOG_SPEED_MM_S):
            raise CommandRefused(
                f"speed_mm_s: {speed_mm_s} must be in (0, {MAX_JOG_SPEED_MM_S:g}] mm/s", Reason.INVALID
            )
        if direction != 0:
            fastest = self.max_jog_speed_mm_s()
            if not speed_mm_s <= fastest:
                raise CommandRefused(
                    f"speed_mm_s: {speed_mm_s} mm/s is above {fastest:.4g} mm/s, the fastest jog "
                    "the worst plant of the box follows within the command budget",
                    Reason.INVALID,
                )
        if not (math.isfinite(hold_s) and 0.0 < hold_s <= MAX_JOG_HOLD_S):
            raise CommandRefused(f"hold_s: {hold_s} must be in (0, {MAX_JOG_HOLD_S:g}] s", Reason.INVALID)
        jog = self.jog
        if direction == 0:
            if jog is not None:
                jog.until_tick = self.tick
            return {"jogging": jog is not None}
        if jog is None:
            if (
                self.state is not MachineState.ENABLED
                or self.current is not None
                or self.queue
                or self.identifying is not None
                or self.braking is not None
            ):
                raise CommandRefused(
                    f"jog: the machine is {self.state.value}"
                    + (" with moves queued" if self.queue else "")
                    + (" identifying" if self.identifying is not None else "")
                    + "; jogging needs enabled and at standstill"
                )
            self.jog = jog = Jog(direction, speed_mm_s, 0, self._hold_mm.copy())
            self._set_state(MachineState.MOVING, "jog")
        elif jog.direction != direction:
            jog.direction = direction  # jog_step ramps through rest before it reverses
        jog.speed_mm_s = speed_mm_s
        jog.until_tick = self.tick + max(1, round(hold_s / self.dt_s))
        return {"jogging": True, "until_tick": jog.until_tick}

    def _jog_reference(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Advance the jog by one period: the reference of all axes, and end the jog once at rest."""
        jog = self.jog
        assert jog is not None
        held = self.tick < jog.until_tick
        target = jog.direction * jog.speed_mm_s if held else 0.0
        accel = float(np.min(self.limits.stop_deceleration_mm_s2))
        x, v, a = jog_step(
            jog.position_mm,
            jog.velocity_mm_s,
            target,
            accel,
            self.dt_s,
            self.limits.soft_min_mm,
            self.limits.soft_max_mm,
        )
        jog.position_mm, jog.velocity_mm_s = x, v
        if v == 0.0 and not held:
            self._hold_mm = x.copy()
            self.jog = None
            self._set_state(MachineState.ENABLED, "jog released")
        return x.copy(), np.full(3, v), np.full(3, a)

    def _op_set_controller(self, kind: ControllerKind) -> dict[str, Any]:
        if kind not in self.controllers:
            raise CommandRefused(f"controller: {kind!r} must be one of {', '.join(self.controllers)}", Reason.INVALID)
        if not self.standstill or self.queue:
            raise CommandRefused("controller: switching needs standstill (no move running or queued)")
        before = self.kind
        self.kind = kind
        self._ctrl_state = self.controller.init(self._measured)
        self.gains_tick = self.tick
        return {"controller": kind, "before": before}

    def _op_set_gains(self, kind: ControllerKind, values: dict[str, list[float]]) -> dict[str, Any]:
        """Replace some gains of ``kind`` at once; the new controller validates them whole."""
        current = self.controllers[kind]
        allowed = gain_names(current)
        for name in values:
            if name not in allowed:
                raise CommandRefused(
                    f"gains.{name}: not a gain of {kind} (one of {', '.join(allowed)})", Reason.INVALID
                )
        changes: dict[str, Any] = {k: np.asarray(v, dtype=np.float64) for k, v in values.items()}
        try:
            updated = dataclasses.replace(current, **changes)
        except ParameterError as exc:
            raise CommandRefused(f"gains.{exc}", Reason.INVALID) from None
        state = self._ctrl_state
        if isinstance(updated, AdaptiveController) and isinstance(state, AdaptiveState) and kind == self.kind:
            est = state.estimates
            if np.any(est < updated.theta_min) or np.any(est > updated.theta_max):
                raise CommandRefused(
                    "gains.theta_min/theta_max: the current estimates would lie outside the new box", Reason.INVALID
                )
        self.controllers[kind] = updated
        self.gains_tick = self.tick
        return {"controller": kind, "gains": gains_of(updated), "applied_tick": self.tick}

    def _op_status(self) -> dict[str, Any]:
        return self.status()

    def _op_gains(self, kind: ControllerKind | None = None) -> dict[str, Any]:
        """The gains of ``kind`` (default: the active controller) with the tick they took effect."""
        name = kind or self.kind
        if name not in self.controllers:
            raise CommandRefused(f"controller: {name!r} must be one of {', '.join(self.controllers)}", Reason.INVALID)
        return {
            "controller": name,
            "active": self.kind,
            "gains": gains_of(self.controllers[name]),
            "applied_tick": self.gains_tick,
        }

    def _op_reset_peak_following_error(self) -> dict[str, Any]:
        self.peak_following_error_mm = np.zeros(3)
        return {"peak_following_error_mm": [0.0, 0.0, 0.0]}

    def _op_inject_fault(
        self, kind: str, axis: int | None = None, jump_mm: float = 1.0, **extra: Any
    ) -> dict[str, Any]:
        """``extra``: what only some HALs take (the emulated CANopen drives' ``emcy_code``, ``cycles``)."""
        inject = self.hal.inject if self.hal.can_inject else None
        if inject is None:
            raise CommandRefused("faults: this HAL cannot inject faults", Reason.NOT_FOUND)
        accepted = self.hal.inject_options
        unknown = [name for name in extra if name not in accepted]
        if unknown:
            raise CommandRefused(f"faults: {', '.join(unknown)}: this HAL's faults take no such option", Reason.INVALID)
        try:
            inject(kind, axis, jump_mm, **extra)
        except ParameterError as exc:
            raise CommandRefused(str(exc), Reason.INVALID) from None
        return {"injected": kind, "axis": axis}

    # ---- the period -------------------------------------------------------------------
    def _abort_all(self, reason: str) -> None:
        self.jog = None
        for active in (self.current, self.settling):
            if active is not None:
                self._finish(active, "aborted", reason)
        self.current = None
        self.settling = None
        for request in self.queue:
            self.events.append(
                {"type": "move", "id": request.id, "state": "aborted", "tick": self.tick, "reason": reason}
            )
        self.queue.clear()

    def _trip(self, code: str, message: str, axis: int | None, detail: str | None = None) -> None:
        """Category 0: zero the command, disable the HAL, latch ``fault``, abort everything.
        ``detail`` (a traceback) goes into the event log with the trip."""
        self._last_command = np.zeros((1, 3))
        self.braking = None
        with contextlib.suppress(HalFault):  # the HAL is already failing; disabling is what matters
            self.hal.write(self.tick, np.zeros(3))
        self.hal.disable()
        self.fault = {"code": code, "message": message, "axis": axis, "tick": self.tick}
        event: Event = {"type": "trip", "tick": self.tick, **self.fault}
        if detail is not None:
            event["detail"] = detail
        self.events.append(event)
        self._abort_all(f"trip: {code}")
        self._set_state(MachineState.FAULT, f"trip: {code}")

    def fail_safe(self, code: str, message: str, detail: str | None = None) -> None:
        """What the loop calls when a period or a command raised something unexpected: the same
        trip, but every step guarded, since the machine's own state may be what is broken.  Once
        faulted it records nothing more (a persistent error would raise every period)."""
        if self.state is MachineState.FAULT and self.fault is not None and self.fault.get("code") == code:
            with contextlib.suppress(Exception):
                self.hal.disable()
            return
        try:
            self._trip(code, message, None, detail)
        except Exception:  # the HAL must end disabled whatever else failed
            self._last_command = np.zeros((1, 3))
            self.braking = None
            self.jog = None
            self.current = None
            self.settling = None
            self.queue.clear()
            with contextlib.suppress(Exception):
                self.hal.disable()
            self.fault = {"code": code, "message": message, "axis": None, "tick": self.tick}
            self.events.append({"type": "trip", "tick": self.tick, **self.fault, "detail": detail})
            self.state = MachineState.FAULT

    def _finish(self, active: ActiveMove, state: str, reason: str | None = None) -> None:
        metrics = None
        if active.metrics.n_samples:
            metrics = active.metrics.finish(active.last_tracking, active.last_sync).summary()
        event: Event = {"type": "move", "id": active.request.id, "state": state, "tick": self.tick, "metrics": metrics}
        if reason:
            event["reason"] = reason
        self.events.append(event)

    def _start_next(self, t_s: float) -> None:
        request = self.queue.popleft()
        try:
            move = request.plan(self._hold_mm.copy(), t_s)
            self._check_move(move)
        except (ParameterError, CommandRefused) as exc:
            self.events.append(
                {"type": "move", "id": request.id, "state": "failed", "tick": self.tick, "reason": str(exc)}
            )
            return
        if self.settling is not None:
            self._finish(self.settling, "done")
            self.settling = None
        ctrl = self.controller
        box = (ctrl.theta_min, ctrl.theta_max) if isinstance(ctrl, AdaptiveController) else None
        self.current = ActiveMove(request, move, self.tick, MetricsAccumulator(1, box, ctrl.command_limit_v), box)
        self.events.append({"type": "move", "id": request.id, "state": "running", "tick": self.tick})
        self._set_state(MachineState.MOVING, f"move {request.id}")

    def _timed(self, call: Callable[..., Any], *args: Any) -> Any:
        """Call a HAL method, adding its duration to :attr:`hal_time_s` (also when it raises)."""
        t0 = time.perf_counter()
        try:
            return call(*args)
        finally:
            self.hal_time_s += time.perf_counter() - t0

    def cycle(self) -> FloatArray:
        """One period: read → estimate → step → write, with interlocks; returns the trace row."""
        t = self.t_s
        self.hal_time_s = 0.0
        self.step_time_s = 0.0
        row = np.full(N_COLUMNS, np.nan)
        row[COL["tick"]] = self.tick
        row[COL["t_s"]] = t
        try:
            measured = self._timed(self.hal.read, self.tick)
        except HalFault as exc:
            if self.state is not MachineState.FAULT:
                self._trip(exc.code, f"HAL read failed: {exc.message}", exc.axis)
            measured = None
        if measured is not None and not np.all(np.isfinite(measured)):
            self._trip("nan", f"measured position is not finite: {measured.tolist()}", None)
            measured = None
        if measured is not None:
            self._measured = np.asarray(measured, dtype=np.float64).reshape(1, 3)
            if self._needs_position:
                # The first reading: the estimator starts where the axes are, not at 0 mm (which
                # would look like a jump of the whole distance in one period).
                self._est_state = self.estimator.init(self._measured)
                self._needs_position = False
        if self.hal.estop_input() and self.state is not MachineState.ESTOP:
            # The HAL's e-stop input, acted on in the period it is read, with no API in between:
            # latched like POST /api/estop (same category); while it stays active a reset re-latches.
            self._op_estop()
            self.events.append({"type": "estop", "source": "hal_input", "tick": self.tick})
        armed = self.armed

        if armed and self.braking is None and self.current is None and self.queue:
            self._start_next(t)
        if armed:
            if self.braking is not None:
                xd, vd, ad = self.braking.ramp.sample(t)
            elif self.current is not None:
                xd, vd, ad = self.current.move.sample(t)
            elif self.jog is not None:
                xd, vd, ad = self._jog_reference()
            else:
                xd, vd, ad = self._hold_mm, np.zeros(3), np.zeros(3)
        else:
            xd, vd, ad = self._measured[0], np.zeros(3), np.zeros(3)
        # The estimator runs in every state: the velocity reported at rest is the measured one.
        t_step = time.perf_counter()
        velocity, self._est_state = self.estimator.step(self._est_state, self._measured, self.dt_s, ad)
        if not np.all(np.isfinite(velocity)):
            if armed:
                self._trip("nan", f"velocity estimate is not finite: {velocity.tolist()}", None)
                armed = False
            self._est_state = self.estimator.init(self._measured)
            velocity = np.zeros((1, 3))
        self._velocity = velocity
        if armed:
            measurement, ref = self._lag_compensated(xd, vd, ad, velocity)
            command, self._ctrl_state = self.controller.step(self._ctrl_state, measurement, ref, self.dt_s)
            self.step_time_s = time.perf_counter() - t_step
            tracking = xd - self._measured
            sync = sync_error(tracking)
            if not np.all(np.isfinite(command)):
                self._trip("nan", f"controller command is not finite: {command.tolist()}", None)
            elif isinstance(self._ctrl_state, AdaptiveState) and not np.all(np.isfinite(self._ctrl_state.estimates)):
                self._trip(
                    "nan", f"adaptive estimates are not finite: {self._ctrl_state.estimates.reshape(-1).tolist()}", None
                )
            else:
                self._check_interlocks(tracking[0], sync[0], vd, xd)
            if self.state in (MachineState.ENABLED, MachineState.MOVING) or self.braking is not None:
                self._last_command = command
                try:
                    self._timed(self.hal.write, self.tick, command[0])
                except HalFault as exc:
                    self._trip(exc.code, exc.message, exc.axis)
            self._record(command, tracking, sync, t)
            row[COL["desired_mm_0"] : COL["desired_mm_0"] + 3] = xd
            braking = self.braking
            if braking is not None:
                if t + self.dt_s > braking.ramp.end_s - 1e-12:
                    self._end_braking("at rest")
                elif self.tick >= braking.deadline_tick:
                    self._end_braking(f"time bound {self.limits.brake_timeout_s:g} s reached")
        else:
            # Not armed: the reference follows the axes, so enabling later is bumpless.
            self._hold_mm = self._measured[0].copy()
            self._last_command = np.zeros((1, 3))
            with contextlib.suppress(HalFault):  # already faulted or disabled; nothing is driven
                self._timed(self.hal.write, self.tick, np.zeros(3))
            tracking = np.zeros((1, 3))
            sync = np.zeros((1, 3))
            row[COL["desired_mm_0"] : COL["desired_mm_0"] + 3] = self._measured[0]

        row[COL["state"]] = STATE_CODES[self.state]
        active = self.current or self.settling
        row[COL["move_id"]] = active.request.id if active is not None else -1
        row[COL["measured_mm_0"] : COL["measured_mm_0"] + 3] = self._measured[0]
        row[COL["velocity_mm_s_0"] : COL["velocity_mm_s_0"] + 3] = self._velocity[0]
        row[COL["tracking_error_mm_0"] : COL["tracking_error_mm_0"] + 3] = tracking[0]
        row[COL["sync_error_mm_0"] : COL["sync_error_mm_0"] + 3] = sync[0]
        row[COL["command_v_0"] : COL["command_v_0"] + 3] = self._last_command[0]
        if isinstance(self._ctrl_state, AdaptiveState):
            row[COL["estimate_0_theta1"] :] = self._ctrl_state.estimates[0].reshape(-1)
        self.tick += 1
        return row

    def _lag_compensated(
        self, xd: FloatArray, vd: FloatArray, ad: FloatArray, velocity: FloatArray
    ) -> tuple[Measurement, Reference]:
        """The controller's inputs for a command that acts ``command_lag_s`` from now (a Smith predictor).

        Until then the drives apply the previous command, so the axes are carried forward over the
        lag τ with the acceleration that command produces on the model θ1 a + θ2 v + d = u (the
        adaptive controller's current estimates, or the nominal θ of the config's adaptive
        controller under PID): x + v·τ + a·τ²/2 and v + a·τ.  The reference is carried forward
        with its own derivatives (over one period of a cycloidal move the neglected jerk term is
        below 10⁻⁵ mm).  Without the previous command in the prediction the loop would not know
        its own delayed action and rings.  With no lag (the sim HAL) the inputs are unchanged.
        """
        tau = self.command_lag_s
        if tau == 0.0:
            return Measurement(self._measured, velocity), Reference(xd, vd, ad)
        theta = self._model_estimates()
        accel = (self._last_command - theta[..., 1] * velocity - theta[..., 2]) / theta[..., 0]
        measured_ahead = self._measured + velocity * tau + 0.5 * accel * tau * tau
        return (
            Measurement(measured_ahead, velocity + accel * tau),
            Reference(xd + vd * tau + 0.5 * ad * tau * tau, vd + ad * tau, ad),
        )

    def _model_estimates(self) -> FloatArray:
        """(1, 3, 3) per axis (θ1, θ2, d) for the lag predictor: the adaptive estimates in force,
        else the initial estimates of an adaptive controller of the config."""
        if isinstance(self._ctrl_state, AdaptiveState):
            return self._ctrl_state.estimates
        for ctrl in self.controllers.values():
            if isinstance(ctrl, AdaptiveController):
                return ctrl.theta0[None, ...]
        raise ParameterError("command lag: no adaptive controller configured to give the predictor a model")

    def _check_interlocks(
        self,
        tracking_mm: FloatArray,
        sync_mm: FloatArray,
        desired_velocity_mm_s: FloatArray,
        desired_mm: FloatArray,
    ) -> None:
        limits = self.limits
        measured = self._measured[0]
        axis = limits.inside_soft_limits(desired_mm, 1e-6)
        if axis is not None:
            self._trip(
                "soft_limit",
                f"axis {axis} desired position {desired_mm[axis]:.6g} mm left the soft limits "
                f"[{limits.soft_min_mm[axis]:g}, {limits.soft_max_mm[axis]:g}] mm",
                axis,
            )
            return
        abs_e = np.abs(tracking_mm)
        np.maximum(self.peak_following_error_mm, abs_e, out=self.peak_following_error_mm)
        limit = self.limits.following_limit_mm(desired_velocity_mm_s)
        over = np.nonzero(~(abs_e <= limit))[0]
        if over.size:
            axis = int(over[0])
            self._trip(
                "following_error",
                f"axis {axis} following error {abs_e[axis]:.4g} mm exceeds its limit {limit[axis]:.4g} mm "
                f"at {abs(desired_velocity_mm_s[axis]):.4g} mm/s",
                axis,
            )
            return
        abs_es = np.abs(sync_mm)
        worst = int(np.argmax(abs_es))
        if not abs_es[worst] <= self.limits.sync_error_trip_mm:
            self._trip(
                "sync_error",
                f"axis {worst} synchronisation error {abs_es[worst]:.4g} mm exceeds "
                f"{self.limits.sync_error_trip_mm:g} mm",
                worst,
            )
            return
        # After following error: it names a failing axis best (an encoder jump is a speed spike too).
        axis = limits.inside_soft_limits(measured, limits.soft_limit_margin_mm)
        if axis is not None:
            self._trip(
                "soft_limit",
                f"axis {axis} measured position {measured[axis]:.6g} mm is beyond its soft "
                f"limits [{limits.soft_min_mm[axis]:g}, {limits.soft_max_mm[axis]:g}] mm by more than "
                f"{limits.soft_limit_margin_mm[axis]:g} mm",
                axis,
            )
            return
        speed = np.abs(self._velocity[0])
        fast = np.nonzero(~(speed <= limits.max_velocity_mm_s + limits.overspeed_margin_mm_s))[0]
        if fast.size:
            axis = int(fast[0])
            self._trip(
                "overspeed",
                f"axis {axis} measured speed {speed[axis]:.4g} mm/s exceeds its limit "
                f"{limits.max_velocity_mm_s[axis]:g} mm/s by more than {limits.overspeed_margin_mm_s[axis]:g} "
                "mm/s",
                axis,
            )

    def _record(self, command: FloatArray, tracking: FloatArray, sync: FloatArray, t_s: float) -> None:
        """Accumulate move metrics and advance the move lifecycle after this period."""
        estimates = self._ctrl_state.estimates if isinstance(self._ctrl_state, AdaptiveState) else None
        for active in (self.current, self.settling):
            if active is not None:
                active.metrics.add(tracking, sync, command, command, estimates)
                active.last_tracking, active.last_sync = tracking, sync
        if self.current is not None and t_s + self.dt_s > self.current.move.end_s - 1e-12:
            # The trajectory ends at the next sample: hold its end, start the next move then.
            done = self.current
            self._hold_mm = np.asarray(done.move.target_mm, dtype=np.float64).copy()
            self.current = None
            if isinstance(done.move, StopRamp):
                self._finish(done, "aborted", "stopped")
            else:
                done.settle_until_s = t_s + self.settle_s
                if self.settling is not None:
                    self._finish(self.settling, "done")
                self.settling = done
            if not self.queue:
                self._set_state(MachineState.ENABLED, "move complete")
        if self.settling is not None and t_s >= self.settling.settle_until_s:
            self._finish(self.settling, "done")
            self.settling = None

    # ---- views ------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        return {
            "state": self.state.value,
            "tick": self.tick,
            "controller": self.kind,
            "fault": self.fault,
            "queue": [r.id for r in itertools.islice(self.queue, STATUS_QUEUE_IDS)],
            "queue_length": len(self.queue),
            "running": self.current.request.id if self.current else None,
            "jogging": self.jog is not None,
            "braking": self.braking is not None,
            "identifying": self.identifying,
            # How much later than written a command acts (the HAL's lag): what an identification
            # fit must shift the commands by.
            "command_lag_s": self.command_lag_s,
            "peak_following_error_mm": self.peak_following_error_mm.tolist(),
            "gains_tick": self.gains_tick,
        }
