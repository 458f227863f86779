"""The machine: state machine, move queue and safety interlocks, advanced one period at a time.

This is the logic of the control loop with no clock and no process around it: the loop process
calls :meth:`Machine.handle` for each pending command (so commands apply only at cycle
boundaries) and then :meth:`Machine.cycle` once per period.  Tests drive it directly.

States: ``disabled`` → ``enabled`` (holding position) → ``moving`` → ``enabled``; ``fault`` and
``estop`` latch and need ``reset`` (→ ``disabled``).  While not enabled the reference tracks the
measured position, so enabling is bumpless.  Every trip zeroes the command, disables the HAL,
aborts the running move and clears the queue.

This module is the commands: :meth:`Machine.handle` matches a command (``commands``) to its
handler.  The state is :class:`server.machine.core.MachineCore`'s and the period
:class:`server.machine.period.MachinePeriod`'s; the modules
beside them hold what needs no state: ``jog`` (a jog's bounds and reference), ``interlocks`` (the
per-period checks), ``moves`` (requests and their plans), ``stops`` (controlled stops), ``lag``
(the command-lag predictor).
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any, assert_never

import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import (
    AdaptiveController,
    AdaptiveState,
    AnyController,
    ControllerKind,
)
from arcsync_core.errors import ParameterError
from arcsync_core.trajectory import StopRamp
from server.hal.base import HalFault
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
from server.machine.gains import gain_names, gains_of
from server.machine.interlocks import Trip
from server.machine.jog import Jog
from server.machine.moves import ExcitationRequest, MoveRequest, QueuedMove
from server.machine.period import MachinePeriod
from server.machine.refusal import CommandRefused, Reason
from server.machine.trace import MachineState

FloatArray = NDArray[np.float64]

STATUS_QUEUE_IDS = 1000
"""How many queued move ids the status lists (``queue_length`` counts them all): 10,000 ids would
not fit the loop's 64 KB status snapshot."""


class Machine(MachinePeriod):
    """One set of three axes under closed-loop control, and the commands it takes; see the module docstring."""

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
        inject = self.hal.inject if self.hal.can_inject else None
        if inject is None:
            raise CommandRefused("faults: this HAL cannot inject faults", Reason.NOT_FOUND)
        extra = {k: v for k, v in (("emcy_code", command.emcy_code), ("cycles", command.cycles)) if v is not None}
        accepted = self.hal.inject_options
        unknown = [name for name in extra if name not in accepted]
        if unknown:
            raise CommandRefused(f"faults: {', '.join(unknown)}: this HAL's faults take no such option", Reason.INVALID)
        try:
            inject(command.kind, command.axis, command.jump_mm, **extra)
        except ParameterError as exc:
            raise CommandRefused(str(exc), Reason.INVALID) from None
        return {"injected": command.kind, "axis": command.axis}

    def status(self) -> Result:
        """The machine's status document (``GET /api/state``'s machine part, the status snapshot)."""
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
