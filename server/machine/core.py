"""The machine's state: how the machine stops, trips and starts a queued move, and the move lifecycle.

:class:`MachineCore` holds every piece of the machine's state (the one place it lives): the
braking ramps (``stops``), the trips, the move lifecycle (queued → running → settling → done).
Its period, read → estimate → step → write with the interlocks (``interlocks``), the jog's
reference (``jog``) and the command-lag predictor (``lag``), is
:class:`server.machine.period.MachinePeriod`'s; the commands that change the state between
periods are :class:`server.machine.machine.Machine`'s, which is that class with ``handle`` on top.
"""

from __future__ import annotations

import contextlib
import itertools
import math
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import (
    AdaptiveController,
    AdaptiveState,
    AnyController,
    ControllerKind,
    ControllerState,
    PidState,
)
from arcsync_core.errors import ParameterError
from arcsync_core.estimators import EstimatorState, VelocityEstimator
from arcsync_core.feasibility import WorstPlant, worst_plant
from arcsync_core.identification import ExcitationMove
from arcsync_core.metrics import MetricsAccumulator
from arcsync_core.trajectory import Move, StopRamp
from server.hal.base import Hal, HalFault
from server.machine.commands import (
    Result,
)
from server.machine.interlocks import Trip
from server.machine.jog import Jog
from server.machine.moves import ActiveMove, ExcitationRequest, QueuedMove
from server.machine.refusal import CommandRefused, Reason
from server.machine.safety import SafetyLimits
from server.machine.step import PeriodOutputs, PeriodStep
from server.machine.stops import Braking
from server.machine.trace import (
    N_COLUMNS,
    MachineState,
    write_trace_row,
)

FloatArray = NDArray[np.float64]

START_GAP_MM = 1e-6
"""How far the axes may stand from a queued move's planned start when it starts [mm]: none by
construction (the queue holds moves only while enabled, and every stop clears it), so more is a
bug, and the move fails rather than jump."""

Event = dict[str, Any]


class MachineCore:
    """The state of one set of three axes under closed-loop control, and its period; see the module docstring."""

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
        self._no_errors = np.zeros((2, 1, 3))
        """The row's tracking and synchronisation errors while not armed (the kernel only reads it)."""
        self._no_estimates = np.full((1, 3, 3), np.nan)
        """The row's estimates under a controller without any (the kernel only reads it)."""
        self._velocity = np.zeros((1, 3))
        self._reference_buffer = np.zeros((3, 3))
        """The armed period's reference, rows position [mm], velocity [mm/s], acceleration [mm/s²]
        (sampled into in place; the kernel only reads it)."""
        self._reference_rows = (self._reference_buffer[0], self._reference_buffer[1], self._reference_buffer[2])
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
        """Time of the period's compiled call (velocity estimate, controller step, screens) in the last
        cycle [s] (0 when not armed)."""
        self._period_step = PeriodStep(sample_period_s, hal.command_lag_cycles * sample_period_s)
        """The packed scalars and scratch space of the period's compiled call."""

    @property
    def command_lag_s(self) -> float:
        """How much later than on the sim HAL a command takes effect [s]: a CANopen drive applies a
        synchronous RPDO at the next SYNC, one period on.  The controller is then given the
        measurement and the reference predicted that far ahead, so its command fits the instant it acts."""
        return self._period_step.lag_s

    @command_lag_s.setter
    def command_lag_s(self, lag_s: float) -> None:
        # Set by callers that know better than the HAL (or to switch the predictor off): the
        # compiled period reads it from its packed scalars, so they are packed again.
        self._period_step.set_lag(lag_s)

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
        # The period updates the state's arrays in place: the machine keeps copies of its own, of
        # the one shape the compiled period takes (it does not check shapes itself).
        if isinstance(state, AdaptiveState):
            estimates = np.array(state.estimates, dtype=np.float64, order="C")
            if estimates.shape != (1, 3, 3):
                raise ParameterError(f"controller_state.estimates: shape {estimates.shape} must be (1, 3, 3)")
            self._ctrl_state = AdaptiveState(estimates)
        else:
            integral = np.array(state.integral_mm_s, dtype=np.float64, order="C")
            if integral.shape != (1, 3):
                raise ParameterError(f"controller_state.integral_mm_s: shape {integral.shape} must be (1, 3)")
            self._ctrl_state = PidState(integral)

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

    # ---- stops and trips ---------------------------------------------------------------------

    def _set_state(self, new: MachineState, reason: str) -> None:
        if new is not self.state:
            self.events.append(
                {"type": "state", "from": self.state.value, "to": new.value, "tick": self.tick, "reason": reason}
            )
            self.state = new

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

    # ---- moves -------------------------------------------------------------------------------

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

    def _finish(self, active: ActiveMove, state: str, reason: str | None = None) -> None:
        metrics = None
        if active.metrics.n_samples:
            metrics = active.metrics.finish(active.last_tracking, active.last_sync).summary()
        event: Event = {"type": "move", "id": active.request.id, "state": state, "tick": self.tick, "metrics": metrics}
        if reason:
            event["reason"] = reason
        self.events.append(event)

    def _record(self, out: PeriodOutputs, t_s: float, estimates: FloatArray | None) -> None:
        """Accumulate move metrics (``out`` the period's command and its tracking and
        synchronisation errors [mm], ``estimates`` the adaptive controller's, (1, 3, 3), or None)
        and advance the move lifecycle after this period."""
        for active in (self.current, self.settling):
            if active is not None:
                active.metrics.add_period(out.errors_mm, out.command_v, estimates)
                # References, not copies: the period after this one writes the other set of
                # outputs (PeriodStep.next_outputs), so these stay this period's values.
                active.last_tracking, active.last_sync = out.tracking_mm, out.sync_mm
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

    # ---- views -------------------------------------------------------------------------------

    def _write_row(
        self,
        row: FloatArray,
        move_id: int,
        desired_mm: FloatArray,
        velocity: FloatArray,
        tracking: FloatArray,
        sync: FloatArray,
        command: FloatArray,
        estimates: bool,
    ) -> None:
        """This period's trace row, from the machine's state and the given values ((3,) or (1, 3)), into ``row``."""
        state = self._ctrl_state
        theta = state.estimates[0] if estimates and isinstance(state, AdaptiveState) else None
        write_trace_row(
            row,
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
        row = np.empty(N_COLUMNS)
        self._write_row(row, -1, self._measured[0], zeros, zeros, zeros, zeros, estimates=False)
        return row
