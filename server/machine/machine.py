"""The machine: state machine, move queue and safety interlocks, advanced one period at a time.

This is the logic of the control loop with no clock and no process around it: the loop process
calls :meth:`Machine.handle` for each pending command (so commands apply only at cycle
boundaries) and then :meth:`Machine.cycle` once per period.  Tests drive it directly.

States: ``disabled`` → ``enabled`` (holding position) → ``moving`` → ``enabled``; ``fault`` and
``estop`` latch and need ``reset`` (→ ``disabled``).  While not enabled the reference tracks the
measured position, so enabling is bumpless.  Every trip zeroes the command, disables the HAL,
aborts the running move and clears the queue.

The machine owns all of its state; the modules beside it hold the parts that need none of it:
``jog`` (a jog's bounds and reference), ``interlocks`` (the per-period checks), ``moves`` (requests
and their plans), ``stops`` (controlled stops), ``lag`` (the command-lag predictor).
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import itertools
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any, assert_never

import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import (
    AdaptiveController,
    AdaptiveState,
    AnyController,
    ControllerKind,
    ControllerState,
    Measurement,
    PidController,
    Reference,
    sync_error,
)
from arcsync_core.errors import ParameterError
from arcsync_core.estimators import EstimatorState, VelocityEstimator
from arcsync_core.feasibility import WorstPlant, worst_plant
from arcsync_core.identification import ExcitationMove
from arcsync_core.metrics import MetricsAccumulator
from arcsync_core.trajectory import Move, StopRamp
from server.hal.base import Hal, HalFault
from server.machine import jog as jogging
from server.machine.commands import (
    ApplyIdentification,
    CancelMove,
    Command,
    Disable,
    Enable,
    Estop,
    GetGains,
    GetStatus,
    Identify,
    InjectFault,
    JogAxes,
    QueueMove,
    Reset,
    ResetPeakFollowingError,
    Result,
    SetController,
    SetGains,
    Stop,
)
from server.machine.interlocks import Trip, check_reference, check_tracking
from server.machine.jog import Jog
from server.machine.lag import lag_compensated
from server.machine.moves import ActiveMove, ExcitationRequest, MoveRequest, QueuedMove
from server.machine.refusal import CommandRefused, Reason
from server.machine.safety import SafetyLimits
from server.machine.stops import Braking
from server.machine.trace import MachineState, trace_row

FloatArray = NDArray[np.float64]

STATUS_QUEUE_IDS = 1000
"""How many queued move ids the status lists (``queue_length`` counts them all): 10,000 ids would
not fit the loop's 64 KB status snapshot."""
START_GAP_MM = 1e-6
"""How far the axes may stand from a queued move's planned start when it starts [mm]: none by
construction (the queue holds moves only while enabled, and every stop clears it), so more is a
bug, and the move fails rather than jump."""

Event = dict[str, Any]


def command_lag_cycles(hal: Hal) -> int:
    """How many periods later than written the HAL applies a command (0 unless it says)."""
    return int(getattr(hal, "command_lag_cycles", 0))


def fault_injector(hal: Hal) -> Callable[..., None] | None:
    """The HAL's test-fault injection, None if it has none."""
    inject: Callable[..., None] | None = getattr(hal, "inject", None)
    return inject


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
        self.queue: deque[QueuedMove] = deque()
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
        self.jog: Jog | None = None
        self.braking: Braking | None = None
        self._needs_position = True
        self.hal_time_s = 0.0
        """Time spent inside the HAL's read and write in the last cycle [s]: with the sim HAL that is
        the simulated plant, which a real drive computes itself, so the loop reports it apart from
        the controller's own compute."""
        self.step_time_s = 0.0
        """Time of the velocity estimate and the controller step in the last cycle [s] (0 when not armed)."""
        self.command_lag_s = command_lag_cycles(hal) * sample_period_s
        """How much later than on the sim HAL a command takes effect [s]: a CANopen drive applies a
        synchronous RPDO at the next SYNC, one period on.  The controller is then given the
        measurement and the reference predicted that far ahead, so its command fits the instant it acts."""

    # ---- properties -------------------------------------------------------------------
    @property
    def controller(self) -> AnyController:
        return self.controllers[self.kind]

    @property
    def controller_state(self) -> ControllerState:
        """The active controller's memory (integrators, adaptive estimates).  Settable, for tests
        that break it on purpose: the machine must trip on what a broken state commands."""
        return self._ctrl_state

    @controller_state.setter
    def controller_state(self, state: ControllerState) -> None:
        self._ctrl_state = state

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
        for queued in itertools.islice(self.queue, 2):
            if isinstance(queued.request, ExcitationRequest):
                return queued.id
        for active in (self.current, self.settling):
            if active is not None and isinstance(active.request, ExcitationRequest):
                return active.request.id
        return None

    def queue_end_mm(self) -> FloatArray:
        """Where the last queued (or the running) move ends: the start of a move queued now."""
        return self._start_of(len(self.queue))

    def _start_of(self, index: int) -> FloatArray:
        """Where queued move ``index`` starts [mm], (3,): where the one before it ends."""
        if index > 0:
            return np.asarray(self.queue[index - 1].plan.target_mm, dtype=np.float64)
        if self.current is not None:
            return np.asarray(self.current.move.target_mm, dtype=np.float64)
        return self._hold_mm.copy()

    # ---- commands (between cycles) ----------------------------------------------------
    def handle(self, command: Command) -> Result:
        """Apply one command at this cycle boundary; returns the result or raises CommandRefused."""
        result: Result
        match command:
            case Enable():
                result = self._enable()
            case Disable():
                result = self._disable()
            case Estop():
                result = self._estop()
            case Reset():
                result = self._reset()
            case Stop():
                result = self._stop()
            case QueueMove(request=request):
                result = self._queue_move(request)
            case CancelMove(move_id=move_id):
                result = self._cancel_move(move_id)
            case JogAxes(direction=direction, speed_mm_s=speed_mm_s, hold_s=hold_s):
                result = self._jog(direction, speed_mm_s, hold_s)
            case Identify(position=position, excitation=excitation):
                result = self._identify(position, excitation)
            case ApplyIdentification():
                result = self._apply_identification(command)
            case SetController(kind=kind):
                result = self._set_controller(self._known_kind(kind))
            case SetGains(kind=kind, values=gains):
                result = self._set_gains(self._known_kind(kind), gains)
            case GetGains(kind=kind):
                result = self._gains(None if kind is None else self._known_kind(kind))
            case GetStatus():
                result = self.status()
            case ResetPeakFollowingError():
                self.peak_following_error_mm = np.zeros(3)
                result = {"peak_following_error_mm": [0.0, 0.0, 0.0]}
            case InjectFault():
                result = self._inject_fault(command)
            case _:
                assert_never(command)
        result.setdefault("tick", self.tick)
        return result

    def _known_kind(self, kind: str) -> ControllerKind:
        """``kind`` as one of the configured controllers, or refused (INVALID)."""
        for known in self.controllers:
            if known == kind:
                return known
        raise CommandRefused(f"controller: {kind!r} must be one of {', '.join(self.controllers)}", Reason.INVALID)

    def _set_state(self, new: MachineState, reason: str) -> None:
        if new is not self.state:
            self.events.append(
                {"type": "state", "from": self.state.value, "to": new.value, "tick": self.tick, "reason": reason}
            )
            self.state = new

    def _enable(self) -> Result:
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
            self._trip(Trip(exc.code, exc.message, exc.axis))
            raise CommandRefused(f"enable: the drive refused: {exc.message}") from None
        # Bumpless: start holding exactly where the axes are, with fresh controller memory.
        # The velocity estimator runs in every state (velocities are reported at rest too), so it
        # already knows how the axes move.  An axis that stands just past a soft limit (within
        # the margin: enable refuses more) is held at the limit, so the reference never leaves it.
        self._hold_mm = np.clip(self._measured[0], self.limits.soft_min_mm, self.limits.soft_max_mm)
        self._ctrl_state = self.controller.init(self._measured)
        self._set_state(MachineState.ENABLED, "enable")
        return {"state": self.state.value}

    def _disable(self) -> Result:
        """Disable; while the axes move, a controlled stop first (the move's own deceleration at
        least), then the torque goes: cutting it at speed lets the axes coast apart."""
        if self.state in (MachineState.ENABLED, MachineState.MOVING):
            plan = self.current.move if self.current is not None else None
            self._brake(MachineState.DISABLED, "disable", self.limits.stop_deceleration(plan))
        return {"state": self.state.value, "braking": self.braking is not None}

    def _estop(self) -> Result:
        """E-stop: latched at once.  Category 0 removes torque now; category 1 first stops all
        axes together at the acceleration limit (bounded by ``brake_timeout_s``), then removes it."""
        moving = self.braking is not None or self.state in (MachineState.ENABLED, MachineState.MOVING)
        if self.limits.estop_category == 1 and moving:
            # A disable already braking hardens to the maximum deceleration and latches as an e-stop.
            self._brake(MachineState.ESTOP, "e-stop", self.limits.max_acceleration_mm_s2)
        else:
            self._stop_now(MachineState.ESTOP, "e-stop")
        return {"state": self.state.value, "braking": self.braking is not None}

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

    def _zero_and_disable(self) -> None:
        """Zero the command and disable the HAL (a failing HAL's write is ignored: disabling matters)."""
        self._last_command = np.zeros((1, 3))
        with contextlib.suppress(HalFault):
            self.hal.write(self.tick, np.zeros(3))
        self.hal.disable()

    def _stop_now(self, then: MachineState, reason: str) -> None:
        """Category 0: zero command, HAL disabled at once."""
        self._abort_all(reason)
        self.braking = None
        self._zero_and_disable()
        self._set_state(then, reason)

    def _end_braking(self, why: str) -> None:
        braking = self.braking
        assert braking is not None
        self.braking = None
        self._zero_and_disable()
        self.events.append(
            {"type": "braking", "tick": self.tick, "reason": braking.reason, "ended": why, "then": braking.then.value}
        )

    def _reset(self) -> Result:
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

    def _stop(self) -> Result:
        """Decelerate the running move under control and clear the queue (not an e-stop)."""
        self._clear_queue("stop")
        if self.jog is not None:
            self.jog.until_tick = self.tick
        if self.current is not None and not isinstance(self.current.move, StopRamp):
            x, v, _ = self.current.move.sample(self.t_s)
            ramp = self.limits.plan_stop(x, v, self.limits.stop_deceleration(self.current.move), self.t_s)
            self.events.append({"type": "move", "id": self.current.request.id, "state": "stopping", "tick": self.tick})
            self.current.move = ramp
        return {"state": self.state.value}

    # ---- the queue ----------------------------------------------------------------------
    def _queue_move(self, request: MoveRequest) -> Result:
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
        # Planned once, now, from where the queue ends: a bad move is refused before it is queued.
        plan = request.plan(self.queue_end_mm(), 0.0)
        self.check_move(plan)
        self._enqueue(QueuedMove(request, plan, self.gains_tick))
        return {"id": request.id, "state": "queued", "position_in_queue": len(self.queue)}

    def _enqueue(self, queued: QueuedMove) -> None:
        self.queue.append(queued)
        self.events.append({"type": "move", "id": queued.id, "state": "queued", "tick": self.tick})

    def check_move(self, move: Move | ExcitationMove) -> None:
        """Refuse a planned move: the soft limits, the kinematic limits, the duration bounds and (for
        moves) whether the worst plant of the box in force can follow it.  An excitation is designed
        to that rule already (identify.py, on the box itself), and sampling its whole length here
        would cost the loop a period."""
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
        """The fastest jog [mm/s] the worst plant follows (:func:`server.machine.jog.max_jog_speed_mm_s`)."""
        return jogging.max_jog_speed_mm_s(self.worst_plant(), self.limits, self.controller.command_limit_v)

    def _identify(self, position: MoveRequest | None, excitation: ExcitationRequest) -> Result:
        """Queue an identification: a move to the excitation's start (None: already there), then
        the excitation.  Only from standstill with nothing queued, so that the trace is the
        excitation alone; both are planned and checked before either is queued."""
        if self.state is not MachineState.ENABLED or not self.standstill or self.queue or self.jog is not None:
            doing = "jogging" if self.jog is not None else "with moves queued" if self.queue else self.state.value
            raise CommandRefused(f"identify: the machine is {doing}; identification needs enabled and at standstill")
        start = self._hold_mm.copy()
        planned: list[QueuedMove] = []
        if position is not None:
            first = position.plan(start, 0.0)
            self.check_move(first)
            planned.append(QueuedMove(position, first, self.gains_tick))
            start = first.target_mm
        try:
            second = excitation.plan(start, 0.0)
            self.check_move(second)
        except ParameterError as exc:
            raise CommandRefused(str(exc), Reason.INVALID) from None
        planned.append(QueuedMove(excitation, second, self.gains_tick))
        for queued in planned:
            self._enqueue(queued)
        return {"id": excitation.id, "state": "queued", "position_move": position.id if position else None}

    def _cancel_move(self, move_id: int) -> Result:
        for index, queued in enumerate(self.queue):
            if queued.id == move_id:
                del self.queue[index]
                self.events.append(
                    {"type": "move", "id": move_id, "state": "aborted", "tick": self.tick, "reason": "cancelled"}
                )
                self._replan(index)
                return {"id": move_id, "state": "aborted"}
        raise CommandRefused(f"moves/{move_id}: not queued (only a queued move can be cancelled; use stop)")

    def _replan(self, index: int) -> None:
        """Plan queued move ``index`` again from where the move before it now ends (one was cancelled
        between them).  One that no longer plans or passes fails now and leaves the queue, and the
        next is replanned in its place; the moves after a replanned one keep their plans (the targets
        are absolute, so their starts did not change)."""
        while index < len(self.queue):
            queued = self.queue[index]
            start = self._start_of(index)
            if np.array_equal(start, queued.plan.start_mm):
                return
            try:
                plan = queued.request.plan(start, 0.0)
                self.check_move(plan)
            except (ParameterError, CommandRefused) as exc:
                del self.queue[index]
                self.events.append(
                    {"type": "move", "id": queued.id, "state": "failed", "tick": self.tick, "reason": str(exc)}
                )
                continue
            self.queue[index] = QueuedMove(queued.request, plan, self.gains_tick)
            return

    def _clear_queue(self, reason: str) -> None:
        for queued in self.queue:
            self.events.append(
                {"type": "move", "id": queued.id, "state": "aborted", "tick": self.tick, "reason": reason}
            )
        self.queue.clear()

    def _start_next(self, t_s: float) -> None:
        """Start the first queued move at ``t_s``: its plan shifted in time, nothing planned again.
        Only a change of the box since it was checked (``PATCH /api/gains``) checks it again."""
        queued = self.queue.popleft()
        try:
            gap_mm = float(np.max(np.abs(self._hold_mm - queued.plan.start_mm)))
            if not gap_mm <= START_GAP_MM:
                raise CommandRefused(f"move {queued.id}: the axes stand {gap_mm:.4g} mm from its planned start")
            if queued.gains_tick != self.gains_tick:
                self.check_move(queued.plan)
        except (ParameterError, CommandRefused) as exc:
            self.events.append(
                {"type": "move", "id": queued.id, "state": "failed", "tick": self.tick, "reason": str(exc)}
            )
            return
        if self.settling is not None:
            self._finish(self.settling, "done")
            self.settling = None
        ctrl = self.controller
        box = (ctrl.theta_min, ctrl.theta_max) if isinstance(ctrl, AdaptiveController) else None
        move = queued.plan.retimed(t_s)
        metrics = MetricsAccumulator(1, box, ctrl.command_limit_v)
        self.current = ActiveMove(queued.request, move, self.tick, metrics, box)
        self.events.append({"type": "move", "id": queued.id, "state": "running", "tick": self.tick})
        self._set_state(MachineState.MOVING, f"move {queued.id}")

    # ---- jog ----------------------------------------------------------------------------
    def _jog(self, direction: int, speed_mm_s: float, hold_s: float) -> Result:
        """Start, renew or release (``direction`` 0) a jog of all axes; see :class:`Jog`."""
        jogging.check_direction_and_speed(direction, speed_mm_s)
        if direction != 0:
            jogging.check_followable(speed_mm_s, self.max_jog_speed_mm_s())
        jogging.check_hold(hold_s)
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

    def _jog_reference(self, jog: Jog) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Advance the jog by one period: the reference of all axes, and end the jog once at rest."""
        x, v, a, ended = jogging.advance(jog, self.tick, self.limits, self.dt_s)
        if ended:
            self._hold_mm = x.copy()
            self.jog = None
            self._set_state(MachineState.ENABLED, "jog released")
        return x, v, a

    # ---- controllers and gains ------------------------------------------------------------
    def _apply_identification(self, command: ApplyIdentification) -> Result:
        """Set θ0, θmin, θmax (each (3, 3): axis × (θ1, θ2, d)) of every adaptive controller at once.

        At standstill only; each updated controller is built (and so validated) before any is
        replaced, so a refusal changes nothing.  The active adaptive controller restarts from the
        new θ0: those are its nominal values now.
        """
        if not self.standstill or self.queue or self.jog is not None:
            raise CommandRefused("apply: identification results apply at standstill (no move running or queued)")
        values = {"theta0": command.theta0, "theta_min": command.theta_min, "theta_max": command.theta_max}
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
            **{k: v.tolist() for k, v in changes.items()},
        }

    def _set_controller(self, kind: ControllerKind) -> Result:
        if not self.standstill or self.queue:
            raise CommandRefused("controller: switching needs standstill (no move running or queued)")
        before = self.kind
        self.kind = kind
        self._ctrl_state = self.controller.init(self._measured)
        self.gains_tick = self.tick
        return {"controller": kind, "before": before}

    def _set_gains(self, kind: ControllerKind, values: dict[str, list[float] | list[list[float]]]) -> Result:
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

    def _gains(self, kind: ControllerKind | None) -> Result:
        """The gains of ``kind`` (default: the active controller) with the tick they took effect."""
        name = kind or self.kind
        return {
            "controller": name,
            "active": self.kind,
            "gains": gains_of(self.controllers[name]),
            "applied_tick": self.gains_tick,
        }

    def _inject_fault(self, command: InjectFault) -> Result:
        """A test fault of the HAL; ``emcy_code`` and ``cycles`` only some HALs take (the emulated
        CANopen drives), and only when given."""
        inject = fault_injector(self.hal)
        if inject is None:
            raise CommandRefused("faults: this HAL cannot inject faults", Reason.NOT_FOUND)
        extra = {k: v for k, v in (("emcy_code", command.emcy_code), ("cycles", command.cycles)) if v is not None}
        accepted = inspect.signature(inject).parameters
        unknown = [name for name in extra if name not in accepted]
        if unknown:
            raise CommandRefused(f"faults: {', '.join(unknown)}: this HAL's faults take no such option", Reason.INVALID)
        try:
            inject(command.kind, command.axis, command.jump_mm, **extra)
        except ParameterError as exc:
            raise CommandRefused(str(exc), Reason.INVALID) from None
        return {"injected": command.kind, "axis": command.axis}

    # ---- the period -------------------------------------------------------------------
    def _abort_all(self, reason: str) -> None:
        self.jog = None
        for active in (self.current, self.settling):
            if active is not None:
                self._finish(active, "aborted", reason)
        self.current = None
        self.settling = None
        self._clear_queue(reason)

    def _trip(self, trip: Trip, detail: str | None = None) -> None:
        """Category 0: zero the command, disable the HAL, latch ``fault``, abort everything.
        ``detail`` (a traceback) goes into the event log with the trip."""
        self.braking = None
        self._zero_and_disable()  # the HAL may be what is failing; disabling is what matters
        self.fault = {"code": trip.code, "message": trip.message, "axis": trip.axis, "tick": self.tick}
        event: Event = {"type": "trip", "tick": self.tick, **self.fault}
        if detail is not None:
            event["detail"] = detail
        self.events.append(event)
        self._abort_all(f"trip: {trip.code}")
        self._set_state(MachineState.FAULT, f"trip: {trip.code}")

    def fail_safe(self, code: str, message: str, detail: str | None = None) -> None:
        """What the loop calls when a period or a command raised something unexpected: the same
        trip, but every step guarded, since the machine's own state may be what is broken.  Once
        faulted it records nothing more (a persistent error would raise every period)."""
        if self.state is MachineState.FAULT and self.fault is not None and self.fault.get("code") == code:
            with contextlib.suppress(Exception):
                self.hal.disable()
            return
        try:
            self._trip(Trip(code, message), detail)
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

    def _timed(self, call: Callable[..., Any], *args: Any) -> Any:
        """Call a HAL method, adding its duration to :attr:`hal_time_s` (also when it raises)."""
        t0 = time.perf_counter()
        try:
            return call(*args)
        finally:
            self.hal_time_s += time.perf_counter() - t0

    def _read(self) -> None:
        """Read the axes (a failing or non-finite reading trips; the last reading stands)."""
        try:
            measured = self._timed(self.hal.read, self.tick)
        except HalFault as exc:
            if self.state is not MachineState.FAULT:
                self._trip(Trip(exc.code, f"HAL read failed: {exc.message}", exc.axis))
            return
        if not np.all(np.isfinite(measured)):
            self._trip(Trip("nan", f"measured position is not finite: {measured.tolist()}"))
            return
        self._measured = np.asarray(measured, dtype=np.float64).reshape(1, 3)
        if self._needs_position:
            # The first reading: the estimator starts where the axes are, not at 0 mm (which
            # would look like a jump of the whole distance in one period).
            self._est_state = self.estimator.init(self._measured)
            self._needs_position = False

    def _reference(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """This period's reference [mm], [mm/s], [mm/s²], (3,) each: the stop ramp, the move, the
        jog or the hold while armed; the axes themselves otherwise."""
        if not self.armed:
            return self._measured[0], np.zeros(3), np.zeros(3)
        if self.braking is not None:
            return self.braking.ramp.sample(t_s)
        if self.current is not None:
            return self.current.move.sample(t_s)
        if self.jog is not None:
            return self._jog_reference(self.jog)
        return self._hold_mm, np.zeros(3), np.zeros(3)

    def cycle(self) -> FloatArray:
        """One period: read → estimate → step → write, with interlocks; returns the trace row."""
        t = self.t_s
        self.hal_time_s = 0.0
        self.step_time_s = 0.0
        self._read()
        if self.hal.estop_input() and self.state is not MachineState.ESTOP:
            # The HAL's e-stop input, acted on in the period it is read, with no API in between:
            # latched like POST /api/estop (same category); while it stays active a reset re-latches.
            self._estop()
            self.events.append({"type": "estop", "source": "hal_input", "tick": self.tick})
        armed = self.armed
        if armed and self.braking is None and self.current is None and self.queue:
            self._start_next(t)
        xd, vd, ad = self._reference(t)
        # The estimator runs in every state: the velocity reported at rest is the measured one.
        t_step = time.perf_counter()
        velocity, self._est_state = self.estimator.step(self._est_state, self._measured, self.dt_s, ad)
        if not np.all(np.isfinite(velocity)):
            if armed:
                self._trip(Trip("nan", f"velocity estimate is not finite: {velocity.tolist()}"))
                armed = False
            self._est_state = self.estimator.init(self._measured)
            velocity = np.zeros((1, 3))
        self._velocity = velocity
        if armed:
            tracking, sync = self._close_loop(xd, vd, ad, velocity, t, t_step)
            desired = xd
        else:
            # Not armed: the reference follows the axes, so enabling later is bumpless.
            self._hold_mm = self._measured[0].copy()
            self._last_command = np.zeros((1, 3))
            with contextlib.suppress(HalFault):  # already faulted or disabled; nothing is driven
                self._timed(self.hal.write, self.tick, np.zeros(3))
            tracking = np.zeros((1, 3))
            sync = np.zeros((1, 3))
            desired = self._measured[0]
        active = self.current or self.settling
        move_id = active.request.id if active is not None else -1
        row = self._row(move_id, desired, self._velocity, tracking, sync, self._last_command, estimates=True)
        self.tick += 1
        return row

    def _close_loop(
        self, xd: FloatArray, vd: FloatArray, ad: FloatArray, velocity: FloatArray, t_s: float, t_step: float
    ) -> tuple[FloatArray, FloatArray]:
        """Step the controller, check the interlocks, write the command and advance the move
        lifecycle and the braking; returns the tracking and synchronisation errors (1, 3) [mm]."""
        measurement, ref = self._lag_compensated(xd, vd, ad, velocity)
        command, self._ctrl_state = self.controller.step(self._ctrl_state, measurement, ref, self.dt_s)
        self.step_time_s = time.perf_counter() - t_step
        tracking = xd - self._measured
        sync = sync_error(tracking)
        if not np.all(np.isfinite(command)):
            self._trip(Trip("nan", f"controller command is not finite: {command.tolist()}"))
        elif isinstance(self._ctrl_state, AdaptiveState) and not np.all(np.isfinite(self._ctrl_state.estimates)):
            estimates = self._ctrl_state.estimates.reshape(-1).tolist()
            self._trip(Trip("nan", f"adaptive estimates are not finite: {estimates}"))
        else:
            trip = check_reference(self.limits, xd)
            if trip is None:
                np.maximum(self.peak_following_error_mm, np.abs(tracking[0]), out=self.peak_following_error_mm)
                trip = check_tracking(self.limits, tracking[0], sync[0], vd, self._measured[0], self._velocity[0])
            if trip is not None:
                self._trip(trip)
        if self.state in (MachineState.ENABLED, MachineState.MOVING) or self.braking is not None:
            self._last_command = command
            try:
                self._timed(self.hal.write, self.tick, command[0])
            except HalFault as exc:
                self._trip(Trip(exc.code, exc.message, exc.axis))
        self._record(command, tracking, sync, t_s)
        braking = self.braking
        if braking is not None:
            if t_s + self.dt_s > braking.ramp.end_s - 1e-12:
                self._end_braking("at rest")
            elif self.tick >= braking.deadline_tick:
                self._end_braking(f"time bound {self.limits.brake_timeout_s:g} s reached")
        return tracking, sync

    def _row(
        self,
        move_id: int,
        desired_mm: FloatArray,
        velocity: FloatArray,
        tracking: FloatArray,
        sync: FloatArray,
        command: FloatArray,
        estimates: bool,
    ) -> FloatArray:
        """This period's trace row from the machine's state and the given values ((3,) or (1, 3))."""
        state = self._ctrl_state
        theta = state.estimates[0] if estimates and isinstance(state, AdaptiveState) else None
        return trace_row(
            self.tick,
            self.t_s,
            self.state,
            move_id,
            desired_mm,
            self._measured[0],
            velocity[0],
            tracking[0],
            sync[0],
            command[0],
            theta,
        )

    def fault_row(self) -> FloatArray:
        """A trace row for a period that raised (the loop's, after :meth:`fail_safe`): the state, the
        last measurement as both desired and measured, zero velocity, errors and command."""
        zeros = np.zeros((1, 3))
        return self._row(-1, self._measured[0], zeros, zeros, zeros, zeros, estimates=False)

    def _lag_compensated(
        self, xd: FloatArray, vd: FloatArray, ad: FloatArray, velocity: FloatArray
    ) -> tuple[Measurement, Reference]:
        """The controller's inputs for a command that acts ``command_lag_s`` from now
        (:func:`server.machine.lag.lag_compensated` on the model of :meth:`_model_estimates`);
        with no lag (the sim HAL) the inputs are unchanged."""
        if self.command_lag_s == 0.0:
            return Measurement(self._measured, velocity), Reference(xd, vd, ad)
        return lag_compensated(
            self.command_lag_s, self._measured, velocity, self._last_command, self._model_estimates(), (xd, vd, ad)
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
    def status(self) -> Result:
        return {
            "state": self.state.value,
            "tick": self.tick,
            "controller": self.kind,
            "fault": self.fault,
            "queue": [queued.id for queued in itertools.islice(self.queue, STATUS_QUEUE_IDS)],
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


def gain_names(controller: AnyController) -> tuple[str, ...]:
    """The fields of a controller that ``PATCH /api/gains`` may change."""
    if isinstance(controller, PidController):
        return ("kp_v_mm", "ki_v_mm_s", "kd_v_s_mm", "ks_v_mm")
    names = ("kp_1_s", "ks_1_s", "k_v_s_mm", "gamma", "theta_min", "theta_max", "theta0")
    return (*names, "epsilon") if controller.robust else names


def gains_of(controller: AnyController) -> dict[str, Any]:
    """The gains in force, as lists (per axis, or per axis × parameter)."""
    return {name: np.asarray(getattr(controller, name)).tolist() for name in gain_names(controller)}
