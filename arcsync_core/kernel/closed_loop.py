"""Whole trials of the closed loop in compiled code, the trials spread over numba's threads.

Per sample k, for each trial: read the encoder (k > 0) → estimate the velocity → controller →
DAC → errors and metrics → record → plant over one period; the same per-trial functions the
numpy-facing APIs call, in the order :func:`arcsync_core.simulate.simulate` documents.  A call
covers samples ``[k_start, k_stop)``; every state array is the caller's, so a run may be cut
into chunks (for progress reports and to bound the noise drawn at once) with nothing lost.

Shapes: n trials, K samples, R recorded trials.  Per-sample inputs (K, 3); states (n, 3),
estimates (n, 3, 3); metrics as :mod:`.metrics_kernel`; ``traces`` (6, R, K, 3): measured,
true position [mm], velocity estimate [mm/s], tracking and sync errors [mm], DAC output [V];
``estimate_traces`` (R, K, 3, 3).
"""

from __future__ import annotations

import numba
import numpy as np

from arcsync_core.kernel.controller_kernel import adaptive_trial, pid_trial
from arcsync_core.kernel.estimator_kernel import estimate_axis
from arcsync_core.kernel.jit import compiled_parallel
from arcsync_core.kernel.metrics_kernel import add_estimates, add_sample
from arcsync_core.kernel.plant_kernel import dac, encoder, lag_constants, trial_step
from arcsync_core.kernel.types import FloatArray

PID = 0
ADAPTIVE = 1

# Indices of the packed constants.
P_DT, P_SUBSTEPS, P_FAST, P_INV_VS2, P_COUNT, P_DAC_LIMIT, P_DAC_STEP, P_CMD_LIMIT = range(8)
E_BLEND, E_W2, E_POSITION_GAIN = range(3)
N_PLANT_CONSTANTS = 8
N_ESTIMATOR_CONSTANTS = 3

T_MEASURED, T_TRUE, T_VELOCITY, T_TRACKING, T_SYNC, T_DRIVE = range(6)


@compiled_parallel
def run_trials(
    k_start: int,
    k_stop: int,
    xd_mm: FloatArray,
    vd_mm_s: FloatArray,
    ad_mm_s2: FloatArray,
    scale1: FloatArray,
    scale2: FloatArray,
    disturbance_v: FloatArray,
    noise_mm: FloatArray,
    noise_first_k: int,
    truth: FloatArray,
    plant_constants: FloatArray,
    estimator_kind: int,
    estimator_constants: FloatArray,
    use_feed: bool,
    true_velocity: bool,
    controller_kind: int,
    params: FloatArray,
    robust: bool,
    projection: bool,
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    measured_mm: FloatArray,
    est_position_mm: FloatArray,
    est_velocity_mm_s: FloatArray,
    integral_mm_s: FloatArray,
    theta: FloatArray,
    acc: FloatArray,
    est_min: FloatArray,
    est_max: FloatArray,
    last_tracking_mm: FloatArray,
    last_sync_mm: FloatArray,
    traces: FloatArray,
    estimate_traces: FloatArray,
) -> None:
    """Advance every trial over samples ``[k_start, k_stop)`` (see the module docstring).

    ``truth`` (n, 4, 3): θ1, θ2, Coulomb and static friction per axis.  ``scale1``/``scale2``
    multiply θ1/θ2 per sample (load changes); ``disturbance_v`` is w(t_k).  ``noise_mm`` holds
    the encoder noise of samples ``noise_first_k`` … ``k_stop − 1`` as (k, n, 3), or has no rows
    when there is none.  ``controller_kind``: :data:`PID` or
    :data:`ADAPTIVE`, ``params`` its packed gains (see :mod:`.controller_kernel`).
    """
    n = x_mm.shape[0]
    recorded = traces.shape[1]
    dt = plant_constants[P_DT]
    substeps = int(plant_constants[P_SUBSTEPS])
    fast = plant_constants[P_FAST]
    inv_vs2 = plant_constants[P_INV_VS2]
    count = plant_constants[P_COUNT]
    dac_limit = plant_constants[P_DAC_LIMIT]
    dac_step = plant_constants[P_DAC_STEP]
    limit = plant_constants[P_CMD_LIMIT]
    blend = estimator_constants[E_BLEND]
    w2 = estimator_constants[E_W2]
    position_gain = estimator_constants[E_POSITION_GAIN]
    noisy = noise_mm.shape[0] > 0
    adaptive = controller_kind == ADAPTIVE
    for i in numba.prange(n):
        # The trial's state in arrays of its own for the chunk, copied in here and out at the end:
        # a row of a shared array passed to a function is a view whose reference count is
        # updated atomically on every use, which cost more than the arithmetic.
        x = x_mm[i].copy()
        v = v_mm_s[i].copy()
        measured = measured_mm[i].copy()
        est_position = est_position_mm[i].copy()
        est_velocity = est_velocity_mm_s[i].copy()
        integral = integral_mm_s[i].copy()
        estimates = theta[i].copy()
        sums = acc[i].copy()
        lowest = est_min[i].copy()
        highest = est_max[i].copy()
        coulomb = truth[i, 2].copy()
        static = truth[i, 3].copy()
        xd = np.empty(3)
        vd = np.empty(3)
        ad = np.empty(3)
        velocity = np.empty(3)
        command = np.empty(3)
        drive = np.empty(3)
        tracking = np.zeros(3)
        sync = np.zeros(3)
        # The lag's constants depend on θ1, θ2 only: kept until a load change moves them.
        theta1_seen = np.full(3, np.nan)
        theta2_seen = np.full(3, np.nan)
        lag = np.empty((3, 4))
        inv_theta2 = np.empty(3)
        net_drive = np.empty(3)
        slow = np.empty(3)
        for k in range(k_start, k_stop):
            for a in range(3):
                xd[a] = xd_mm[k, a]
                vd[a] = vd_mm_s[k, a]
                ad[a] = ad_mm_s2[k, a]
            if k > 0:
                for a in range(3):
                    reading = x[a] + noise_mm[k - noise_first_k, i, a] if noisy else x[a]
                    measured[a] = encoder(reading, count)
            for a in range(3):
                if true_velocity:
                    velocity[a] = v[a]
                else:
                    vel, pos = estimate_axis(
                        estimator_kind,
                        est_position[a],
                        est_velocity[a],
                        measured[a],
                        dt,
                        blend,
                        w2,
                        position_gain,
                        ad[a] if use_feed else 0.0,
                    )
                    est_position[a] = pos
                    est_velocity[a] = vel
                    velocity[a] = vel
            if adaptive:
                adaptive_trial(
                    measured, velocity, xd, vd, ad, estimates, params, robust, projection, limit, dt, command, estimates
                )
            else:
                pid_trial(measured, velocity, xd, vd, integral, params, limit, dt, command, integral)
            for a in range(3):
                drive[a] = dac(command[a], dac_limit, dac_step)
                tracking[a] = xd[a] - measured[a]
            mean = (tracking[0] + tracking[1] + tracking[2]) * (1.0 / 3.0)
            for a in range(3):
                sync[a] = tracking[a] - mean
            add_sample(sums, tracking, sync, drive, command, limit)
            if adaptive:
                add_estimates(lowest, highest, estimates, k == 0)
            if i < recorded:
                for a in range(3):
                    traces[T_MEASURED, i, k, a] = measured[a]
                    traces[T_TRUE, i, k, a] = x[a]
                    traces[T_VELOCITY, i, k, a] = velocity[a]
                    traces[T_TRACKING, i, k, a] = tracking[a]
                    traces[T_SYNC, i, k, a] = sync[a]
                    traces[T_DRIVE, i, k, a] = drive[a]
                if adaptive:
                    for a in range(3):
                        for j in range(3):
                            estimate_traces[i, k, a, j] = estimates[a, j]
            for a in range(3):
                t1 = truth[i, 0, a] * scale1[k, a]
                t2 = truth[i, 1, a] * scale2[k, a]
                if t1 != theta1_seen[a] or t2 != theta2_seen[a]:
                    theta1_seen[a] = t1
                    theta2_seen[a] = t2
                    lag_constants(dt, substeps, t1 / t2, lag, a)
                    inv_theta2[a] = 1.0 / t2
                net_drive[a] = drive[a] - disturbance_v[k, a]
            trial_step(x, v, net_drive, lag, inv_theta2, coulomb, static, dt, substeps, fast, inv_vs2, slow)
        x_mm[i] = x
        v_mm_s[i] = v
        measured_mm[i] = measured
        est_position_mm[i] = est_position
        est_velocity_mm_s[i] = est_velocity
        integral_mm_s[i] = integral
        theta[i] = estimates
        acc[i] = sums
        est_min[i] = lowest
        est_max[i] = highest
        if k_stop > k_start:
            last_tracking_mm[i] = tracking
            last_sync_mm[i] = sync
