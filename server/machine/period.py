"""The machine's period: read → estimate → step → write, with the interlocks screened every period.

:class:`MachinePeriod` is :class:`~server.machine.core.MachineCore` (the state, the stops and
trips, the move lifecycle) with its period on top; :class:`server.machine.machine.Machine` adds the
commands.  One period, armed:

1. read the axes (a failing or non-finite reading trips);
2. the HAL's e-stop input; the next queued move starts when nothing runs;
3. the reference: the stop ramp, the move, the jog or the hold (the axes themselves when not armed);
4.-5. in one compiled call (:func:`arcsync_core.kernel.live_kernel.live_period`, on state arrays
   the machine owns and which it updates in place) the velocity estimate (trips when not
   finite), the command-lag prediction, the controller step, the tracking and synchronisation
   errors, the screens (command and estimates finite, reference within the soft limits,
   following and synchronisation error, measured position and speed), the peak following error
   and the trace row's vectors; only when a screen fails do the numpy checks of
   :mod:`server.machine.interlocks` run, to name the axis and the limit in the trip;
6. the command to the HAL while still armed, the move's metrics and lifecycle, the stop ramp's end.

A period's own cost is the loop's budget (``arcsync bench loop``): the hot path keeps to few
Python calls and fewer numpy calls, each of which costs about a microsecond on 3-element arrays
before it computes anything.  Time inside the HAL is counted apart (:attr:`hal_time_s`); the
compiled call's is the period's compute (:attr:`step_time_s`).
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import AdaptiveController, AdaptiveState, PidState
from arcsync_core.errors import ParameterError
from arcsync_core.kernel.live_kernel import VELOCITY_NOT_FINITE, idle_period, live_period
from arcsync_core.kernel.period_kernel import (
    COMMAND_NOT_FINITE,
    ESTIMATES_NOT_FINITE,
    PASSES,
    REFERENCE_OUTSIDE,
    write_vectors,
)
from server.hal.base import HalFault
from server.machine import jog as jogging
from server.machine.core import MachineCore
from server.machine.interlocks import Trip, all_finite, check_reference, check_tracking
from server.machine.jog import Jog
from server.machine.step import PeriodOutputs
from server.machine.trace import COMMAND_COLUMNS, ESTIMATES_AT, N_COLUMNS, STATE_CODES, VECTORS_AT, MachineState

FloatArray = NDArray[np.float64]

_ENABLED = MachineState.ENABLED
_MOVING = MachineState.MOVING


class MachinePeriod(MachineCore):
    """The machine's state (:class:`MachineCore`) and its period; see the module docstring."""

    def cycle(self) -> FloatArray:
        """One period: read → estimate → step → write, with interlocks; returns the trace row."""
        row = np.empty(N_COLUMNS)
        self.cycle_into(row)
        return row

    def cycle_into(self, row: FloatArray) -> None:
        """:meth:`cycle`, writing the period's trace row into ``row`` (N_COLUMNS,): the loop
        process passes its ring row, so that a period allocates no row of its own."""
        tick = self.tick
        t = self.t_s
        self.hal_time_s = 0.0
        self.step_time_s = 0.0
        self._read(tick)
        if self.hal.estop_input() and self.state is not MachineState.ESTOP:
            # The HAL's e-stop input, acted on in the period it is read, with no API in between:
            # latched like POST /api/estop (same category); while it stays active a reset re-latches.
            self._estop()
            self.events.append({"type": "estop", "source": "hal_input", "tick": tick})
        state = self.state
        armed = state is _ENABLED or state is _MOVING or self.braking is not None  # self.armed, inline
        if armed and self.braking is None and self.current is None and self.queue:
            self._start_next(t)
        xd, vd, ad = self._reference(t, armed)
        # The estimator runs in every state (the velocity reported at rest is the measured one);
        # armed, the whole period's arithmetic is one compiled call on the machine's state arrays.
        est = self._est_state
        ctrl_state = self._ctrl_state
        estimates = ctrl_state.estimates if isinstance(ctrl_state, AdaptiveState) else self._no_estimates
        step = self._period_step
        setup = step.prepare(self.controller, self.estimator)
        if armed:
            integral = ctrl_state.integral_mm_s if isinstance(ctrl_state, PidState) else step.no_integral
            model = self._model_estimates() if self.command_lag_s != 0.0 else estimates
            out = step.next_outputs()
            command = out.command_v
            bounds = self.limits.bounds
            t_step = time.perf_counter()
            verdict = live_period(
                setup,
                est.position_mm,
                est.velocity_mm_s,
                self._measured,
                xd,
                vd,
                ad,
                self.dt_s,
                self.controller.kernel_params(),
                self._last_command,
                model,
                integral,
                estimates,
                command,
                step.scratch,
                bounds.packed,
                bounds.screens,
                self.peak_following_error_mm,
                out.errors_mm,
                row,
                VECTORS_AT,
                ESTIMATES_AT,
            )
            if verdict != VELOCITY_NOT_FINITE:
                self.step_time_s = time.perf_counter() - t_step
                self._velocity = est.velocity_mm_s
                self._close_loop(row, verdict, out, estimates, xd, vd, t)
            else:
                self._trip(Trip("nan", f"velocity estimate is not finite: {est.velocity_mm_s.tolist()}"))
                self._restart_estimator()
                self._idle(row, tick, estimates, rewrite=True)
        else:
            # Not armed: the reference follows the axes, so enabling later is bumpless.
            verdict = idle_period(
                setup,
                est.position_mm,
                est.velocity_mm_s,
                self._measured,
                step.zero_reference,
                self.dt_s,
                estimates,
                row,
                VECTORS_AT,
                ESTIMATES_AT,
            )
            if verdict == VELOCITY_NOT_FINITE:
                self._restart_estimator()
            else:
                self._velocity = est.velocity_mm_s
            self._idle(row, tick, estimates, rewrite=verdict == VELOCITY_NOT_FINITE)
        active = self.current or self.settling
        row[0] = tick
        row[1] = t
        row[2] = STATE_CODES[self.state]
        row[3] = active.request.id if active is not None else -1
        self.tick = tick + 1

    def _restart_estimator(self) -> None:
        """The estimate was not finite: the estimator starts afresh at the axes, the velocity 0."""
        self._est_state = self.estimator.init(self._measured)
        self._velocity = np.zeros((1, 3))

    def _idle(self, row: FloatArray, tick: int, estimates: FloatArray, *, rewrite: bool) -> None:
        """A period that closes no loop, after its estimate: hold where the axes are, 0 V to the
        HAL; with ``rewrite`` the row's vectors written here (the kernel's are not usable)."""
        measured = self._measured
        self._hold_mm = measured[0].copy()
        self._last_command = command = np.zeros((1, 3))
        with contextlib.suppress(HalFault):  # already faulted or disabled; nothing is driven
            self._timed_write(tick, command[0])
        if rewrite:
            write_vectors(
                row,
                VECTORS_AT,
                measured[0],
                measured,
                self._velocity,
                self._no_errors,
                command,
                estimates,
                ESTIMATES_AT,
            )

    def _read(self, tick: int) -> None:
        """Read the axes (a failing or non-finite reading trips; the last reading stands)."""
        fault: HalFault | None = None
        t0 = time.perf_counter()
        try:
            measured = self.hal.read(tick)
        except HalFault as exc:
            fault = exc
        finally:  # the read's duration is the HAL's, also when it raises
            self.hal_time_s += time.perf_counter() - t0
        if fault is not None:
            if self.state is not MachineState.FAULT:
                self._trip(Trip(fault.code, f"HAL read failed: {fault.message}", fault.axis))
            return
        values = np.asarray(measured, dtype=np.float64)
        if not all_finite(values.ravel().tolist()):
            self._trip(Trip("nan", f"measured position is not finite: {measured.tolist()}"))
            return
        self._measured = values.reshape(1, 3)
        if self._needs_position:
            # The first reading: the estimator starts where the axes are, not at 0 mm (which
            # would look like a jump of the whole distance in one period).
            self._est_state = self.estimator.init(self._measured)
            self._needs_position = False

    def _timed_write(self, tick: int, command_v: FloatArray) -> None:
        """Write the command (3,) [V] to the HAL, adding the write's duration to :attr:`hal_time_s`
        (also when it raises)."""
        t0 = time.perf_counter()
        try:
            self.hal.write(tick, command_v)
        finally:
            self.hal_time_s += time.perf_counter() - t0

    def _reference(self, t_s: float, armed: bool) -> tuple[FloatArray, FloatArray, FloatArray]:
        """This period's reference [mm], [mm/s], [mm/s²], (3,) each: the stop ramp, the move, the
        jog or the hold while armed; the axes themselves otherwise."""
        # Sampled into the machine's own buffer and views (the kernel only reads them, and no
        # reference is kept past its period), and the period step's zero vector for the hold's rates.
        if not armed:
            return self._measured[0], self._period_step.zero_reference, self._period_step.zero_reference
        if self.braking is not None:
            self.braking.ramp.sample_into(self._reference_buffer, t_s)
            return self._reference_rows
        if self.current is not None:
            self.current.move.sample_into(self._reference_buffer, t_s)
            return self._reference_rows
        if self.jog is not None:
            return self._jog_reference(self.jog)
        return self._hold_mm, self._period_step.zero_reference, self._period_step.zero_reference

    def _jog_reference(self, jog: Jog) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Advance the jog by one period: the reference of all axes, and end the jog once at rest."""
        x, v, a, ended = jogging.advance(jog, self.tick, self.limits, self.dt_s)
        if ended:
            self._hold_mm = x.copy()
            self.jog = None
            self._set_state(MachineState.ENABLED, "jog released")
        return x, v, a

    def _close_loop(
        self,
        row: FloatArray,
        verdict: int,
        out: PeriodOutputs,
        estimates: FloatArray,
        xd: FloatArray,
        vd: FloatArray,
        t_s: float,
    ) -> None:
        """After the period's compiled call (``verdict`` its screens', ``out`` its command and
        errors): trip on what failed, write the command and advance the move lifecycle and the
        braking; the row's vectors are in ``row`` already."""
        command = out.command_v
        if verdict != PASSES:
            self._act_on(verdict, command, estimates, xd, vd, out.tracking_mm, out.sync_mm)
        state = self.state
        if state is _ENABLED or state is _MOVING or self.braking is not None:
            self._last_command = command
            try:
                self._timed_write(self.tick, command[0])
            except HalFault as exc:
                self._trip(Trip(exc.code, exc.message, exc.axis))
        self._record(out, t_s, estimates if estimates is not self._no_estimates else None)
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

    def _model_estimates(self) -> FloatArray:
        """(1, 3, 3) per axis (θ1, θ2, d) for the lag predictor: the adaptive estimates in force,
        else the initial estimates of an adaptive controller of the config."""
        if isinstance(self._ctrl_state, AdaptiveState):
            return self._ctrl_state.estimates
        for ctrl in self.controllers.values():
            if isinstance(ctrl, AdaptiveController):
                return ctrl.theta0[None, ...]
        raise ParameterError("command lag: no adaptive controller configured to give the predictor a model")
