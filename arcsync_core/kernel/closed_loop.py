"""Whole trials of the closed loop in compiled code, blocks of trials spread over numba's threads.

Per sample k, for each trial: read the encoder (k > 0) → estimate the velocity → controller →
DAC → errors and metrics → record → plant over one period; the same per-trial functions the
numpy-facing APIs call, in the order :func:`arcsync_core.simulate.simulate` documents.  A call
covers samples ``[k_start, k_stop)``; every state array is the caller's, so a run may be cut
into chunks (for progress reports and to bound the noise drawn at once) with nothing lost.

The trials go in blocks of :data:`BLOCK` that advance a sample at a time together, so that the
axes the plant leaves to its friction sub-steps (slow, reversing, breaking away) are stepped
for the whole block in one vectorised loop (:func:`.plant_kernel.friction_substep`, the same
function :func:`.plant_kernel.trial_step` calls).  Each trial's arithmetic is the same sequence
of operations whatever its block and thread: the results do not depend on ``workers``, and
equal the per-trial step APIs' to the bit (``tests/core/test_closed_loop_blocks.py``).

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
from arcsync_core.kernel.plant_kernel import SLOW, dac, encoder, friction_substep, lag_constants, lag_sample
from arcsync_core.kernel.types import FloatArray

PID = 0
ADAPTIVE = 1

# Indices of the packed constants.
P_DT, P_SUBSTEPS, P_FAST, P_INV_VS2, P_COUNT, P_DAC_LIMIT, P_DAC_STEP, P_CMD_LIMIT = range(8)
E_BLEND, E_W2, E_POSITION_GAIN = range(3)
N_PLANT_CONSTANTS = 8
N_ESTIMATOR_CONSTANTS = 3

T_MEASURED, T_TRUE, T_VELOCITY, T_TRACKING, T_SYNC, T_DRIVE = range(6)

BLOCK = 16
"""Trials that advance a sample at a time together in one thread: their samples are independent
chains of dependent operations, which the CPU overlaps where one trial alone left it waiting."""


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
    h = dt / substeps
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
    for b in numba.prange((n + BLOCK - 1) // BLOCK):
        first = b * BLOCK
        m = min(BLOCK, n - first)
        # The block's states in arrays of its own for the chunk, copied in here and out at the
        # end (row j is trial first + j): its trials advance a sample at a time together.
        x = x_mm[first : first + m].copy()
        v = v_mm_s[first : first + m].copy()
        measured = measured_mm[first : first + m].copy()
        est_position = est_position_mm[first : first + m].copy()
        est_velocity = est_velocity_mm_s[first : first + m].copy()
        integral = integral_mm_s[first : first + m].copy()
        estimates = theta[first : first + m].copy()
        sums = acc[first : first + m].copy()
        lowest = est_min[first : first + m].copy()
        highest = est_max[first : first + m].copy()
        coulomb = truth[first : first + m, 2].copy()
        static = truth[first : first + m, 3].copy()
        tracking = last_tracking_mm[first : first + m].copy()
        sync = last_sync_mm[first : first + m].copy()
        # The lag's constants depend on θ1, θ2 only: kept until a load change moves them.
        theta1_seen = np.full((m, 3), np.nan)
        theta2_seen = np.full((m, 3), np.nan)
        lag = np.empty((m, 3, 4))
        inv_theta2 = np.empty((m, 3))
        net_drive = np.empty((m, 3))
        # The axes left to the friction sub-steps this sample: (trial row, axis) pairs.
        slow_row = np.empty(3 * m, dtype=np.int64)
        slow_axis = np.empty(3 * m, dtype=np.int64)
        sx = np.empty(3 * m)
        sv = np.empty(3 * m)
        su = np.empty(3 * m)
        s_inv_theta2 = np.empty(3 * m)
        s_coulomb = np.empty(3 * m)
        s_static = np.empty(3 * m)
        s_decay = np.empty(3 * m)
        s_lag = np.empty(3 * m)
        # One trial's vectors as the per-trial functions take them (rows of the block's arrays
        # passed as views would have their reference counts updated on every call).
        xd = np.empty(3)
        vd = np.empty(3)
        ad = np.empty(3)
        position = np.empty(3)
        velocity = np.empty(3)
        integral_row = np.empty(3)
        command = np.empty(3)
        drive = np.empty(3)
        tracking_row = np.empty(3)
        sync_row = np.empty(3)
        estimates_row = np.empty((3, 3))
        scratch_lag = np.empty((3, 4))
        for k in range(k_start, k_stop):
            for a in range(3):
                xd[a] = xd_mm[k, a]
                vd[a] = vd_mm_s[k, a]
                ad[a] = ad_mm_s2[k, a]
            n_slow = 0
            for j in range(m):
                i = first + j
                if k > 0:
                    for a in range(3):
                        reading = x[j, a] + noise_mm[k - noise_first_k, i, a] if noisy else x[j, a]
                        measured[j, a] = encoder(reading, count)
                for a in range(3):
                    position[a] = measured[j, a]
                    if true_velocity:
                        velocity[a] = v[j, a]
                    else:
                        vel, pos = estimate_axis(
                            estimator_kind,
                            est_position[j, a],
                            est_velocity[j, a],
                            position[a],
                            dt,
                            blend,
                            w2,
                            position_gain,
                            ad[a] if use_feed else 0.0,
                        )
                        est_position[j, a] = pos
                        est_velocity[j, a] = vel
                        velocity[a] = vel
                if adaptive:
                    for a in range(3):
                        for c in range(3):
                            estimates_row[a, c] = estimates[j, a, c]
                    adaptive_trial(
                        position,
                        velocity,
                        xd,
                        vd,
                        ad,
                        estimates_row,
                        params,
                        robust,
                        projection,
                        limit,
                        dt,
                        command,
                        estimates_row,
                    )
                    for a in range(3):
                        for c in range(3):
                            estimates[j, a, c] = estimates_row[a, c]
                else:
                    for a in range(3):
                        integral_row[a] = integral[j, a]
                    pid_trial(position, velocity, xd, vd, integral_row, params, limit, dt, command, integral_row)
                    for a in range(3):
                        integral[j, a] = integral_row[a]
                for a in range(3):
                    drive[a] = dac(command[a], dac_limit, dac_step)
                    tracking_row[a] = xd[a] - position[a]
                mean = (tracking_row[0] + tracking_row[1] + tracking_row[2]) * (1.0 / 3.0)
                for a in range(3):
                    sync_row[a] = tracking_row[a] - mean
                    tracking[j, a] = tracking_row[a]
                    sync[j, a] = sync_row[a]
                add_sample(sums, j, tracking_row, sync_row, drive, command, limit)
                if adaptive:
                    add_estimates(lowest, highest, j, estimates_row, k == 0)
                if i < recorded:
                    for a in range(3):
                        traces[T_MEASURED, i, k, a] = position[a]
                        traces[T_TRUE, i, k, a] = x[j, a]
                        traces[T_VELOCITY, i, k, a] = velocity[a]
                        traces[T_TRACKING, i, k, a] = tracking_row[a]
                        traces[T_SYNC, i, k, a] = sync_row[a]
                        traces[T_DRIVE, i, k, a] = drive[a]
                    if adaptive:
                        for a in range(3):
                            for c in range(3):
                                estimate_traces[i, k, a, c] = estimates_row[a, c]
                for a in range(3):
                    t1 = truth[i, 0, a] * scale1[k, a]
                    t2 = truth[i, 1, a] * scale2[k, a]
                    if t1 != theta1_seen[j, a] or t2 != theta2_seen[j, a]:
                        theta1_seen[j, a] = t1
                        theta2_seen[j, a] = t2
                        lag_constants(dt, substeps, t1 / t2, scratch_lag, a)
                        for c in range(4):
                            lag[j, a, c] = scratch_lag[a, c]
                        inv_theta2[j, a] = 1.0 / t2
                    u = drive[a] - disturbance_v[k, a]
                    net_drive[j, a] = u
                    xa, va, done = lag_sample(
                        x[j, a],
                        v[j, a],
                        u,
                        inv_theta2[j, a],
                        coulomb[j, a],
                        static[j, a],
                        lag[j, a, 0],
                        lag[j, a, 1],
                        dt,
                        fast,
                    )
                    x[j, a] = xa
                    v[j, a] = va
                    if done == SLOW:
                        slow_row[n_slow] = j
                        slow_axis[n_slow] = a
                        n_slow += 1
            # The slow axes of every trial of the block side by side, gathered into arrays of
            # their own: a loop over them is vectorised (exp included), where one trial's three
            # axes at most left the CPU waiting on each sub-step's result.
            if n_slow == 0:
                continue
            for s in range(n_slow):
                j = slow_row[s]
                a = slow_axis[s]
                sx[s] = x[j, a]
                sv[s] = v[j, a]
                su[s] = net_drive[j, a]
                s_inv_theta2[s] = inv_theta2[j, a]
                s_coulomb[s] = coulomb[j, a]
                s_static[s] = static[j, a]
                s_decay[s] = lag[j, a, 2]
                s_lag[s] = lag[j, a, 3]
            for _ in range(substeps):
                for s in range(n_slow):
                    xa, va = friction_substep(
                        sx[s],
                        sv[s],
                        su[s],
                        s_inv_theta2[s],
                        s_coulomb[s],
                        s_static[s],
                        s_decay[s],
                        s_lag[s],
                        h,
                        inv_vs2,
                    )
                    sx[s] = xa
                    sv[s] = va
            for s in range(n_slow):
                x[slow_row[s], slow_axis[s]] = sx[s]
                v[slow_row[s], slow_axis[s]] = sv[s]
        x_mm[first : first + m] = x
        v_mm_s[first : first + m] = v
        measured_mm[first : first + m] = measured
        est_position_mm[first : first + m] = est_position
        est_velocity_mm_s[first : first + m] = est_velocity
        integral_mm_s[first : first + m] = integral
        theta[first : first + m] = estimates
        acc[first : first + m] = sums
        est_min[first : first + m] = lowest
        est_max[first : first + m] = highest
        last_tracking_mm[first : first + m] = tracking
        last_sync_mm[first : first + m] = sync
