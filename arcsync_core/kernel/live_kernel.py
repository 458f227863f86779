"""The live loop's period in one compiled call: the velocity estimate, the command-lag prediction,
the controller step and the screens, on state arrays the machine owns and updates in place.

:func:`live_period` is what :class:`server.machine.period.MachinePeriod` calls once per period.
It runs the same per-trial functions as the numpy APIs (:func:`.estimator_kernel.estimate_axis`
under :meth:`VelocityEstimator.step`, :func:`.controller_kernel.pid_trial` and
:func:`.controller_kernel.adaptive_trial` under the controllers' ``step``,
:func:`.period_kernel.screen_period`), with the same floating-point operations in the same order
as those and as :func:`server.machine.lag.lag_compensated`, so a period's numbers are bit for bit
those of the numpy path; what it saves is the Python between them (the state objects, the arrays
and the calls a period made, each about a microsecond).

Why one call with many arguments rather than several: a compiled call costs ~0.4 µs to enter
and ~50 ns per array argument, against ~1 µs per Python call and object it replaces.  The scalars
a period needs but which change only with the controller or the estimator are packed once into
``setup`` (rows named below: :data:`N_SETUP`), built by
:func:`server.machine.step.pack_setup`.

Shapes: the estimator's state ``est_position_mm``, ``est_velocity_mm_s`` (1, 3) (the new
velocity estimate is left in ``est_velocity_mm_s``: it is the period's estimate); ``measured_mm``
(1, 3); the reference ``xd_mm``, ``vd_mm_s``, ``ad_mm_s2`` (3,); ``params`` the controller's
packed gains (N_PARAMS, 3); ``last_command_v`` (1, 3) and ``model`` (1, 3, 3) for the
prediction (read only when the lag is not 0); the controller's state, ``integral_mm_s`` (1, 3)
for PID and ``theta`` (1, 3, 3) for AC/ARC (the other is a dummy of the machine's that is never
written; under PID ``theta`` holds the NaN estimates the trace row shows); ``command_v`` (1, 3)
out; ``scratch`` (5, 3) the predicted inputs; the screens' ``bounds``, ``peak_mm``, ``errors_mm``
and ``row`` as :func:`.period_kernel.screen_period`.
"""

from __future__ import annotations

import math

from arcsync_core.kernel.controller_kernel import adaptive_trial, pid_trial
from arcsync_core.kernel.estimator_kernel import estimate_axis
from arcsync_core.kernel.jit import compiled
from arcsync_core.kernel.metrics_kernel import add_estimates, add_sample
from arcsync_core.kernel.period_kernel import PASSES, screen_period
from arcsync_core.kernel.types import FloatArray

# Rows of ``setup``.
EST_KIND, BLEND, W2, POSITION_GAIN, USE_FEED, CTRL_KIND, ROBUST_ON, PROJECTION_ON, LIMIT_V, LAG_S = range(10)
N_SETUP = 10
PID_KIND = 0.0
"""``setup[CTRL_KIND]`` of PID; any other value is AC/ARC (:data:`ADAPTIVE_KIND`)."""
ADAPTIVE_KIND = 1.0

VELOCITY_NOT_FINITE = 5
"""What :func:`live_period` returns when the velocity estimate is not finite: nothing after the
estimate ran (the estimator's state holds the non-finite values; the caller starts it afresh)."""

# Rows of ``scratch``: the controller's inputs carried forward over the command lag.
_X, _V, _XD, _VD = range(4)


@compiled
def estimate_into(
    setup: FloatArray,
    est_position_mm: FloatArray,
    est_velocity_mm_s: FloatArray,
    measured_mm: FloatArray,
    ad_mm_s2: FloatArray,
    dt_s: float,
) -> bool:
    """The velocity estimate of one trial in place: the estimator's state (1, 3) each takes the
    new position state and velocity (:func:`.estimator_kernel.estimate_axis`, the feed being the
    reference acceleration ``ad_mm_s2`` (3,) when ``setup[USE_FEED]``).  Whether every velocity
    is finite."""
    kind = int(setup[EST_KIND])
    feed_on = setup[USE_FEED] != 0.0
    finite = True
    for a in range(3):
        v, p = estimate_axis(
            kind,
            est_position_mm[0, a],
            est_velocity_mm_s[0, a],
            measured_mm[0, a],
            dt_s,
            setup[BLEND],
            setup[W2],
            setup[POSITION_GAIN],
            ad_mm_s2[a] if feed_on else 0.0,
        )
        est_position_mm[0, a] = p
        est_velocity_mm_s[0, a] = v
        if not math.isfinite(v):
            finite = False
    return finite


@compiled
def _predict(
    lag_s: float,
    measured_mm: FloatArray,
    velocity_mm_s: FloatArray,
    last_command_v: FloatArray,
    model: FloatArray,
    xd_mm: FloatArray,
    vd_mm_s: FloatArray,
    ad_mm_s2: FloatArray,
    scratch: FloatArray,
) -> None:
    """The controller's inputs ``lag_s`` [s] ahead into ``scratch``: the operations of
    :func:`server.machine.lag.lag_compensated`, in its order (numpy evaluates left to right)."""
    tau = lag_s
    for a in range(3):
        v = velocity_mm_s[0, a]
        accel = (last_command_v[0, a] - model[0, a, 1] * v - model[0, a, 2]) / model[0, a, 0]
        scratch[_X, a] = measured_mm[0, a] + v * tau + 0.5 * accel * tau * tau
        scratch[_V, a] = v + accel * tau
        scratch[_XD, a] = xd_mm[a] + vd_mm_s[a] * tau + 0.5 * ad_mm_s2[a] * tau * tau
        scratch[_VD, a] = vd_mm_s[a] + ad_mm_s2[a] * tau


@compiled
def live_period(
    setup: FloatArray,
    est_position_mm: FloatArray,
    est_velocity_mm_s: FloatArray,
    measured_mm: FloatArray,
    xd_mm: FloatArray,
    vd_mm_s: FloatArray,
    ad_mm_s2: FloatArray,
    dt_s: float,
    params: FloatArray,
    last_command_v: FloatArray,
    model: FloatArray,
    integral_mm_s: FloatArray,
    theta: FloatArray,
    command_v: FloatArray,
    scratch: FloatArray,
    bounds: FloatArray,
    screens: bool,
    peak_mm: FloatArray,
    errors_mm: FloatArray,
    row: FloatArray,
    vectors_at: int,
    estimates_at: int,
) -> int:
    """An armed period's arithmetic (see the module docstring for the shapes): the estimate
    (:func:`estimate_into`; :data:`VELOCITY_NOT_FINITE` and nothing more when it is not finite),
    the inputs predicted over ``setup[LAG_S]`` (unchanged when 0), the controller step into
    ``command_v`` with its state updated in place, then :func:`.period_kernel.screen_period` on
    the reference and the measurement as they are (not predicted).  Returns the screens' verdict
    (``PASSES`` or the first failure's code)."""
    if not estimate_into(setup, est_position_mm, est_velocity_mm_s, measured_mm, ad_mm_s2, dt_s):
        return VELOCITY_NOT_FINITE
    lag_s = setup[LAG_S]
    if lag_s != 0.0:
        _predict(lag_s, measured_mm, est_velocity_mm_s, last_command_v, model, xd_mm, vd_mm_s, ad_mm_s2, scratch)
        x_in = scratch[_X]
        v_in = scratch[_V]
        xd_in = scratch[_XD]
        vd_in = scratch[_VD]
    else:
        x_in = measured_mm[0]
        v_in = est_velocity_mm_s[0]
        xd_in = xd_mm
        vd_in = vd_mm_s
    limit_v = setup[LIMIT_V]
    adaptive = setup[CTRL_KIND] != PID_KIND
    if adaptive:
        state = theta[0]
        adaptive_trial(
            x_in,
            v_in,
            xd_in,
            vd_in,
            ad_mm_s2,
            state,
            params,
            setup[ROBUST_ON] != 0.0,
            setup[PROJECTION_ON] != 0.0,
            limit_v,
            dt_s,
            command_v[0],
            state,
        )
    else:
        integral = integral_mm_s[0]
        pid_trial(x_in, v_in, xd_in, vd_in, integral, params, limit_v, dt_s, command_v[0], integral)
    return screen_period(
        xd_mm,
        vd_mm_s,
        measured_mm,
        est_velocity_mm_s,
        command_v,
        theta,
        adaptive,
        bounds,
        screens,
        peak_mm,
        errors_mm,
        row,
        vectors_at,
        estimates_at,
    )


@compiled
def idle_period(
    setup: FloatArray,
    est_position_mm: FloatArray,
    est_velocity_mm_s: FloatArray,
    measured_mm: FloatArray,
    ad_mm_s2: FloatArray,
    dt_s: float,
    theta: FloatArray,
    row: FloatArray,
    vectors_at: int,
    estimates_at: int,
) -> int:
    """A period that closes no loop: the estimate (:data:`VELOCITY_NOT_FINITE` and nothing more
    when it is not finite), then the row's vectors with the axes as the reference, zero errors
    and command, and the estimates ``theta`` (1, 3, 3) (NaN under PID).  ``PASSES`` otherwise."""
    if not estimate_into(setup, est_position_mm, est_velocity_mm_s, measured_mm, ad_mm_s2, dt_s):
        return VELOCITY_NOT_FINITE
    for a in range(3):
        row[vectors_at + a] = measured_mm[0, a]
        row[vectors_at + 3 + a] = measured_mm[0, a]
        row[vectors_at + 6 + a] = est_velocity_mm_s[0, a]
        row[vectors_at + 9 + a] = 0.0
        row[vectors_at + 12 + a] = 0.0
        row[vectors_at + 15 + a] = 0.0
        for j in range(3):
            row[estimates_at + 3 * a + j] = theta[0, a, j]
    return PASSES


@compiled
def add_period_metrics(
    acc: FloatArray,
    est_min: FloatArray,
    est_max: FloatArray,
    errors_mm: FloatArray,
    command_v: FloatArray,
    limit_v: float,
    estimates: FloatArray,
    with_estimates: bool,
    first: bool,
) -> None:
    """One period into a move's metrics (one trial: ``acc`` (1, 7, 3), the estimate ranges
    (1, 3, 3)), as :meth:`arcsync_core.metrics.MetricsAccumulator.add` with the command as the
    drive: :func:`.metrics_kernel.add_sample` on the errors ``errors_mm`` (2, 1, 3) and
    ``command_v`` (1, 3), and with ``with_estimates`` :func:`.metrics_kernel.add_estimates` on
    ``estimates`` (1, 3, 3) (``first``: the ranges start here)."""
    add_sample(acc[0], errors_mm[0, 0], errors_mm[1, 0], command_v[0], command_v[0], limit_v)
    if with_estimates:
        add_estimates(est_min[0], est_max[0], estimates[0], first)
