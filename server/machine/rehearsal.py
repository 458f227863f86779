"""A rehearsal of the next period: its pure computations run once on throwaway results, to warm the caches.

The loop sleeps through most of each period, and on a shared host other processes run on its core
meanwhile and evict its code and data from the core's caches.  Measured in the loop process on
this 2-core host, every part of a period then took 4-8 times what it takes back to back (the
estimator and controller step 20-40 µs instead of 7, the period's own work 80-100 µs instead of
15-20): each numpy call and each Python function runs from memory, not from cache.

So after its sleep, in the spin before the deadline that it would otherwise spend idle, the loop
calls :meth:`Rehearsal.run`, as often as fits, the last shortly before the deadline: the steps the
next period will take on the machine's current state (the reading's checks on the last reading,
the e-stop input, the reference sample, the compiled call of estimate, controller step, errors,
screens and row, the metrics), every result thrown away.  Nothing of the machine changes: the
compiled call, which updates the states it is given in place, is given copies of the estimator's
and the controller's states and the rehearsal's own scratch arrays, the reference is only
sampled (a jog, whose reference advances as it is read, is not rehearsed), the e-stop input is
only asked, and the row, the peak and the metrics go to scratch objects of the rehearsal's own.
The HAL is neither read nor written.  The period then finds what it needs in the caches.  The
real period still does, and checks, everything itself.
"""

from __future__ import annotations

import math
import time

import numpy as np

from arcsync_core.controllers import AdaptiveState
from arcsync_core.kernel.live_kernel import idle_period, live_period
from arcsync_core.metrics import MetricsAccumulator
from server.machine.interlocks import all_finite
from server.machine.period import MachinePeriod
from server.machine.trace import ESTIMATES_AT, N_COLUMNS, STATE_CODES, VECTORS_AT, MachineState


class Rehearsal:
    """Scratch space for rehearsing one machine's periods (see the module docstring)."""

    def __init__(self) -> None:
        self._row = np.empty(N_COLUMNS)
        self._errors = np.empty((2, 1, 3))
        self._peak = np.zeros(3)
        self._command = np.zeros((1, 3))
        self._scratch = np.zeros((5, 3))
        # Copies of the machine's estimator and controller states: the compiled period updates
        # the states it is given in place, so the rehearsal gives it these.
        self._est_position = np.zeros((1, 3))
        self._est_velocity = np.zeros((1, 3))
        self._integral = np.zeros((1, 3))
        self._theta = np.zeros((1, 3, 3))
        self._metrics: MetricsAccumulator | None = None
        self._metrics_box: object = None

    def run(self, machine: MachinePeriod, stop_at_s: float = math.inf) -> bool:
        """Rehearse the next period of ``machine`` (its state unchanged), giving up at its stages'
        boundaries once ``time.perf_counter()`` passes ``stop_at_s``: a rehearsal must not delay the
        period it prepares.  Any error is left for the period itself to meet and act on: a
        rehearsal has no effect, not even a failing one.  Returns whether it rehearsed every stage
        the period will run (False: it gave up at ``stop_at_s``, or met an error)."""
        try:
            return self._run(machine, stop_at_s)
        except Exception:  # the real period meets the same error and trips on it
            return False

    def _run(self, machine: MachinePeriod, stop_at_s: float) -> bool:
        # Private members of the machine are read here, never written (the period step's packed
        # scalars are a cache of the controller's, which the period packs alike): the rehearsal
        # is its shadow.
        t_s = machine.t_s
        dt_s = machine.dt_s
        # The period's first steps: the reading's checks (on the last reading; the HAL is not
        # read), the e-stop input (a query), the state.
        measured = machine._measured
        all_finite(np.asarray(measured[0], dtype=np.float64).ravel().tolist())
        machine.hal.estop_input()
        machine_state = machine.state
        armed = (
            machine_state is MachineState.ENABLED or machine_state is MachineState.MOVING or machine.braking is not None
        )
        if machine.braking is not None:
            xd, vd, ad = machine.braking.ramp.sample(t_s)
        elif machine.current is not None:
            xd, vd, ad = machine.current.move.sample(t_s)
        else:
            xd, vd, ad = machine._hold_mm, np.zeros(3), np.zeros(3)
        est = machine._est_state
        position, velocity = self._est_position, self._est_velocity
        np.copyto(position, est.position_mm)
        np.copyto(velocity, est.velocity_mm_s)
        ctrl_state = machine._ctrl_state
        adaptive = isinstance(ctrl_state, AdaptiveState)
        if isinstance(ctrl_state, AdaptiveState):
            np.copyto(self._theta, ctrl_state.estimates)
            estimates = self._theta
        else:
            np.copyto(self._integral, ctrl_state.integral_mm_s)
            estimates = machine._no_estimates
        step = machine._period_step
        setup = step.prepare(machine.controller, machine.estimator)
        if not armed:
            idle_period(setup, position, velocity, measured, step.zero_reference, dt_s, estimates, self._row, *_AT)
            return True  # the period closes no loop
        if time.perf_counter() > stop_at_s:
            return False
        model = machine._model_estimates() if machine.command_lag_s != 0.0 else estimates
        bounds = machine.limits.bounds
        self._peak[:] = machine.peak_following_error_mm  # the machine's own peak is not touched
        errors = self._errors
        command = self._command
        live_period(
            setup,
            position,
            velocity,
            measured,
            xd,
            vd,
            ad,
            dt_s,
            machine.controller.kernel_params(),
            machine._last_command,
            model,
            self._integral,
            estimates,
            command,
            self._scratch,
            bounds.packed,
            bounds.screens,
            self._peak,
            errors,
            self._row,
            *_AT,
        )
        if time.perf_counter() > stop_at_s:
            return False
        active = machine.current or machine.settling
        if active is not None:
            if self._metrics is None or self._metrics_box is not active.box:
                # Of the same kind as the move's own (its box decides which sums it keeps).
                self._metrics = MetricsAccumulator(1, active.box, machine.controller.command_limit_v)
                self._metrics_box = active.box
            self._metrics.add_period(errors, command, estimates if adaptive else None)
        row = self._row
        row[0] = machine.tick
        row[1] = t_s
        row[2] = STATE_CODES[machine_state]
        row[3] = active.request.id if active is not None else -1
        return True


_AT = (VECTORS_AT, ESTIMATES_AT)
