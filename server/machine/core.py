"""The machine's state and its period: what one cycle does, and how the machine stops, trips and starts a queued move.

:class:`MachineCore` holds every piece of the machine's state (the one place it lives) and advances
it one period at a time (:meth:`MachineCore.cycle`): read → estimate → step → write, with the
interlocks (``interlocks``), the braking ramps (``stops``), the jog's reference (``jog``), the
command-lag predictor (``lag``) and the move lifecycle (queued → running → settling → done).  The
commands that change the state between periods are :class:`server.machine.machine.Machine`'s,
which is this class with ``handle`` on top.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import time
from collections import deque
from collections.abc import Callable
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
)
from arcsync_core.errors import ParameterError
from arcsync_core.estimators import EstimatorState, VelocityEstimator
from arcsync_core.feasibility import WorstPlant, worst_plant
from arcsync_core.identification import ExcitationMove
from arcsync_core.kernel.period_kernel import (
    COMMAND_NOT_FINITE,
    ESTIMATES_NOT_FINITE,
    PASSES,
    REFERENCE_OUTSIDE,
    screen_period,
    write_vectors,
)
from arcsync_core.metrics import MetricsAccumulator
from arcsync_core.trajectory import Move, StopRamp
from server.hal.base import Hal, HalFault
from server.machine import jog as jogging
from server.machine.commands import (
    Result,
)
from server.machine.interlocks import Trip, all_finite, check_reference, check_tracking
from server.machine.jog import Jog
from server.machine.lag import lag_compensated
from server.machine.moves import ActiveMove, ExcitationRequest, QueuedMove
from server.machine.refusal import CommandRefused, Reason
from server.machine.safety import SafetyLimits
from server.machine.stops import Braking
from server.machine.trace import (
    COMMAND_COLUMNS,
    ESTIMATES_AT,
    N_COLUMNS,
    STATE_CODES,
    VECTORS_AT,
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
        self.command_lag_s = hal.command_lag_cycles * sample_period_s
        """How much later than on the sim HAL a command takes effect [s]: a CANopen drive applies a
        synchronous RPDO at the next SYNC, one period on.  The controller is then given the
        measurement and the reference predicted that far ahead, so its command fits the instant it acts."""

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

    # ---- the period --------------------------------------------------------------------------

    def _jog_reference(self, jog: Jog) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Advance the jog by one period: the reference of all axes, and end the jog once at rest."""
        x, v, a, ended = jogging.advance(jog, self.tick, self.limits, self.dt_s)
        if ended:
            self._hold_mm = x.copy()
            self.jog = None
            self._set_state(MachineState.ENABLED, "jog released")
        return x, v, a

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
        values = np.asarray(measured, dtype=np.float64)
        flat = values.ravel().tolist()
        if not all_finite(flat):
            self._trip(Trip("nan", f"measured position is not finite: {measured.tolist()}"))
            return
        self._measured = values.reshape(1, 3)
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
        row = np.empty(N_COLUMNS)
        self.cycle_into(row)
        return row

    def cycle_into(self, row: FloatArray) -> None:
        """:meth:`cycle`, writing the period's trace row into ``row`` (N_COLUMNS,): the loop
        process passes its ring row, so that a period allocates no row of its own."""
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
        if not all_finite(velocity.ravel().tolist()):
            if armed:
                self._trip(Trip("nan", f"velocity estimate is not finite: {velocity.tolist()}"))
                armed = False
            self._est_state = self.estimator.init(self._measured)
            velocity = np.zeros((1, 3))
        self._velocity = velocity
        if armed:
            self._close_loop(row, xd, vd, ad, velocity, t, t_step)
        else:
            # Not armed: the reference follows the axes, so enabling later is bumpless.
            self._hold_mm = self._measured[0].copy()
            self._last_command = np.zeros((1, 3))
            with contextlib.suppress(HalFault):  # already faulted or disabled; nothing is driven
                self._timed(self.hal.write, self.tick, np.zeros(3))
            estimates, _ = self._row_estimates()
            measured = self._measured
            write_vectors(
                row,
                VECTORS_AT,
                measured[0],
                measured,
                velocity,
                self._no_errors,
                self._last_command,
                estimates,
                ESTIMATES_AT,
            )
        active = self.current or self.settling
        row[0] = self.tick
        row[1] = t
        row[2] = STATE_CODES[self.state]
        row[3] = active.request.id if active is not None else -1
        self.tick += 1

    def _row_estimates(self) -> tuple[FloatArray, bool]:
        """The active controller's estimates (1, 3, 3) for the row and the screens, and whether it
        has any (else a NaN block, which the row stores and the screens do not check)."""
        state = self._ctrl_state
        if isinstance(state, AdaptiveState):
            return state.estimates, True
        return self._no_estimates, False

    def _close_loop(
        self,
        row: FloatArray,
        xd: FloatArray,
        vd: FloatArray,
        ad: FloatArray,
        velocity: FloatArray,
        t_s: float,
        t_step: float,
    ) -> None:
        """Step the controller, check the interlocks, write the command and advance the move
        lifecycle and the braking; the row's vectors go into ``row``.

        The errors, the screens, the peak and the row's vectors are one compiled call
        (:func:`arcsync_core.kernel.period_kernel.screen_period`); only when a screen fails do the
        numpy checks (:mod:`server.machine.interlocks`) run, to find the axis and word the trip."""
        measurement, ref = self._lag_compensated(xd, vd, ad, velocity)
        command, self._ctrl_state = self.controller.step(self._ctrl_state, measurement, ref, self.dt_s)
        self.step_time_s = time.perf_counter() - t_step
        errors = np.empty((2, 1, 3))
        estimates, adaptive = self._row_estimates()
        bounds = self.limits.bounds
        verdict = screen_period(
            xd,
            vd,
            self._measured,
            velocity,
            command,
            estimates,
            adaptive,
            bounds.packed,
            bounds.screens,
            self.peak_following_error_mm,
            errors,
            row,
            VECTORS_AT,
            ESTIMATES_AT,
        )
        tracking, sync = errors[0], errors[1]
        if verdict != PASSES:
            self._act_on(verdict, command, estimates, xd, vd, tracking, sync)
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
        if self._last_command is not command:  # zeroed by a trip or the end of a stop
            row[COMMAND_COLUMNS] = self._last_command[0]

    def _act_on(
        self,
        verdict: int,
        command: FloatArray,
        estimates: FloatArray,
        xd: FloatArray,
        vd: FloatArray,
        tracking: FloatArray,
        sync: FloatArray,
    ) -> None:
        """Trip on what the period's screens found (``verdict``, a failure code of
        :func:`screen_period`): the numpy checks name the axis and the limit."""
        if verdict == COMMAND_NOT_FINITE:
            self._trip(Trip("nan", f"controller command is not finite: {command.tolist()}"))
            return
        if verdict == ESTIMATES_NOT_FINITE:
            self._trip(Trip("nan", f"adaptive estimates are not finite: {estimates.reshape(-1).tolist()}"))
            return
        trip = None
        if verdict == REFERENCE_OUTSIDE:
            trip = check_reference(self.limits, xd)
            if trip is None:
                # The check passes what its screen refused (they are built to agree): the check
                # decides, and the period goes on as a passing reference does.
                peak = self.peak_following_error_mm
                np.maximum(peak, np.abs(tracking[0]), out=peak)
        if trip is None:
            trip = check_tracking(self.limits, tracking[0], sync[0], vd, self._measured[0], self._velocity[0])
        if trip is not None:
            self._trip(trip)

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
