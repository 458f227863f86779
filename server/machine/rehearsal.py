"""A rehearsal of the next period: its pure computations run once on throwaway results, to warm the caches.

The loop sleeps through most of each period, and on a shared host other processes run on its core
meanwhile and evict its code and data from the core's caches.  Measured in the loop process on
this 2-core host, every part of a period then took 4-8 times what it takes back to back (the
estimator and controller step 20-40 µs instead of 7, the period's own work 80-100 µs instead of
15-20): each numpy call and each Python function runs from memory, not from cache.

So after its sleep, in the spin before the deadline that it would otherwise spend idle, the loop
calls :meth:`Rehearsal.run`: the steps the next period will take on the machine's current state
(the reference sample, the velocity estimate, the controller step, the errors, the interlock
screens, a trace row, the metrics), every result thrown away.  Nothing of the machine changes:
the estimator and controller steps are pure (they return new states), the reference is only
sampled (a jog, whose reference advances as it is read, is not rehearsed), and the row and the
metrics go to scratch objects of the rehearsal's own.  The HAL is not touched.  The period then
finds what it needs in the caches.  The real period still does, and checks, everything itself.
"""

from __future__ import annotations

import contextlib
import math
import time

import numpy as np

from arcsync_core.controllers import AdaptiveState, sync_error
from arcsync_core.metrics import MetricsAccumulator
from server.machine.core import MachineCore
from server.machine.interlocks import reference_passes, tracking_passes
from server.machine.trace import N_COLUMNS, write_trace_floats


class Rehearsal:
    """Scratch space for rehearsing one machine's periods (see the module docstring)."""

    def __init__(self) -> None:
        self._row = np.empty(N_COLUMNS)
        self._metrics: MetricsAccumulator | None = None
        self._metrics_box: object = None

    def run(self, machine: MachineCore, stop_at_s: float = math.inf) -> None:
        """Rehearse the next period of ``machine`` (its state unchanged), giving up at its stages'
        boundaries once ``time.perf_counter()`` passes ``stop_at_s``: a rehearsal must not delay the
        period it prepares.  Any error is left for the period itself to meet and act on: a
        rehearsal has no effect, not even a failing one."""
        with contextlib.suppress(Exception):  # the real period meets the same error and trips on it
            self._run(machine, stop_at_s)

    def _run(self, machine: MachineCore, stop_at_s: float) -> None:
        # Private members of the machine are read here, never written: the rehearsal is its shadow.
        t_s = machine.t_s
        dt_s = machine.dt_s
        measured = machine._measured
        measured.ravel().tolist()
        if machine.braking is not None:
            xd, vd, ad = machine.braking.ramp.sample(t_s)
        elif machine.current is not None:
            xd, vd, ad = machine.current.move.sample(t_s)
        else:
            xd, vd, ad = machine._hold_mm, np.zeros(3), np.zeros(3)
        velocity, _ = machine.estimator.step(machine._est_state, measured, dt_s, ad)
        velocity_list = velocity.ravel().tolist()
        if not machine.armed or time.perf_counter() > stop_at_s:
            return
        measurement, reference = machine._lag_compensated(xd, vd, ad, velocity)
        command, state = machine.controller.step(machine._ctrl_state, measurement, reference, dt_s)
        if time.perf_counter() > stop_at_s:
            return
        tracking = xd - measured
        sync = sync_error(tracking)
        desired_list = xd.ravel().tolist()
        tracking_list = tracking.ravel().tolist()
        sync_list = sync.ravel().tolist()
        command_list = command.ravel().tolist()
        estimates = state.estimates if isinstance(state, AdaptiveState) else None
        if estimates is not None:
            estimates.ravel().tolist()
        bounds = machine.limits.bounds
        reference_passes(bounds, desired_list)
        measured_list = measured.ravel().tolist()
        tracking_passes(bounds, tracking_list, sync_list, vd.ravel().tolist(), measured_list, velocity_list)
        vectors = [*desired_list, *measured_list, *velocity_list, *tracking_list, *sync_list, *command_list]
        theta = estimates[0] if estimates is not None else None
        write_trace_floats(self._row, machine.tick, t_s, machine.state, -1, vectors, theta)
        active = machine.current or machine.settling
        if active is not None:
            if self._metrics is None or self._metrics_box is not active.box:
                # Of the same kind as the move's own (its box decides which sums it keeps).
                self._metrics = MetricsAccumulator(1, active.box, machine.controller.command_limit_v)
                self._metrics_box = active.box
            self._metrics.add(tracking, sync, command, command, estimates)
