"""Whole trials of the closed loop in compiled code, blocks of trials spread over numba's threads.

Per sample k, for each trial: read the encoder (k > 0) → estimate the velocity → controller →
DAC → errors and metrics → record → plant over one period; the same per-trial functions the
numpy-facing APIs call, in the order :func:`arcsync_core.simulate.simulate` documents.  A call
covers samples ``[k_start, k_stop)``; every state array is the caller's, so a run may be cut
into chunks (for progress reports and to bound the noise drawn at once) with nothing lost.

The trials go in blocks of :data:`BLOCK` that advance a sample at a time together, stage by
stage over every axis of the block: encoder and estimator, controller (a trial at a time, its
axes coupled), DAC, errors and metrics (:func:`.metrics_kernel.add_samples_flat`), the plant's
exact step (:func:`.plant_kernel.lag_sample`), then the friction sub-steps of the axes left
slow, gathered (:func:`.plant_kernel.friction_substep`, the function
:func:`.plant_kernel.trial_step` calls).  A trial's sample alone is one long chain of dependent
operations, which left the CPU waiting on each result; a stage's iterations are independent, so
the CPU overlaps them or they vectorise (measured on one core, reference scenario, ARC: 152 ns
per trial and sample a trial at a time, 111 with the sub-steps gathered, 77 in stages).  Each
trial's arithmetic is the same sequence of operations whatever its block and thread: the results
do not depend on ``workers``, and equal the per-trial step APIs' to the bit
(``tests/core/test_closed_loop_blocks.py``).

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
from arcsync_core.kernel.jit import compiled, compiled_parallel
from arcsync_core.kernel.metrics_kernel import N_ROWS, add_estimates_flat, add_samples_flat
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

BLOCK = 32
"""Trials that advance a sample at a time together in one thread: their samples are independent
chains of dependent operations, which the CPU overlaps where one trial alone left it waiting."""

LANES = 8
"""The vectorised sub-step loop's width (AVX2: 4 doubles, unrolled twice by LLVM)."""


def block_size(n_trials: int, threads: int) -> int:
    """Trials per block: :data:`BLOCK`, fewer when there are too few trials to give every
    thread a block."""
    return max(1, min(BLOCK, -(-n_trials // max(1, threads))))


@compiled
def take_rows(src: FloatArray, first: int, m: int) -> FloatArray:
    """A copy of trials ``first`` … ``first + m − 1`` of ``src`` (n, …), laid out flat."""
    rows = src[first : first + m]
    out = np.empty(rows.size)
    for index, value in enumerate(rows.flat):
        out[index] = value
    return out


@compiled
def put_rows(dst: FloatArray, first: int, flat: FloatArray) -> None:
    """Write back what :func:`take_rows` took, ``flat`` into trials ``first`` … of ``dst``."""
    rows = dst[first : first + flat.size // (dst.size // dst.shape[0])]
    for index in range(flat.size):
        rows.flat[index] = flat[index]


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
    block_trials: int,
) -> None:
    """Advance every trial over samples ``[k_start, k_stop)`` (see the module docstring).

    ``truth`` (n, 4, 3): θ1, θ2, Coulomb and static friction per axis.  ``scale1``/``scale2``
    multiply θ1/θ2 per sample (load changes); ``disturbance_v`` is w(t_k).  ``noise_mm`` holds
    the encoder noise of samples ``noise_first_k`` … ``k_stop − 1`` as (k, n, 3), or has no rows
    when there is none.  ``controller_kind``: :data:`PID` or
    :data:`ADAPTIVE`, ``params`` its packed gains (see :mod:`.controller_kernel`).
    ``block_trials``: how many trials advance together (:func:`block_size`); it changes no
    number.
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
    size = max(1, block_trials)
    for b in numba.prange((n + size - 1) // size):
        first = b * size
        m = min(size, n - first)
        axes = 3 * m
        # The block's states, copied in here and out at the end, laid out flat: axis a of trial
        # first + j at 3 j + a (estimates: 9 j + 3 a + c; metrics: row r at sums[r, 3 j + a]).
        x = take_rows(x_mm, first, m)
        v = take_rows(v_mm_s, first, m)
        measured = take_rows(measured_mm, first, m)
        est_position = take_rows(est_position_mm, first, m)
        est_velocity = take_rows(est_velocity_mm_s, first, m)
        integral = take_rows(integral_mm_s, first, m)
        estimates = take_rows(theta, first, m)
        lowest = take_rows(est_min, first, m)
        highest = take_rows(est_max, first, m)
        coulomb = take_rows(truth[:, 2], first, m)
        static = take_rows(truth[:, 3], first, m)
        tracking = take_rows(last_tracking_mm, first, m)
        sync = take_rows(last_sync_mm, first, m)
        sums = np.empty((N_ROWS, axes))
        for j in range(m):
            for a in range(3):
                for r in range(N_ROWS):
                    sums[r, 3 * j + a] = acc[first + j, r, a]
        velocity = np.empty(axes)
        command = np.empty(axes)
        drive = np.empty(axes)
        feed = np.zeros(axes)
        desired = np.empty(axes)
        # The lag's constants depend on θ1, θ2 only: kept until a load change moves them.
        theta1_seen = np.full(axes, np.nan)
        theta2_seen = np.full(axes, np.nan)
        decay = np.empty(axes)
        lag_s = np.empty(axes)
        sub_decay = np.empty(axes)
        sub_lag_s = np.empty(axes)
        inv_theta2 = np.empty(axes)
        net_drive = np.empty(axes)
        done = np.empty(axes, dtype=np.int64)
        # The axes left to the friction sub-steps this sample, and their values gathered.
        slow = np.empty(axes, dtype=np.int64)
        sx = np.empty(axes + LANES)
        sv = np.empty(axes + LANES)
        su = np.empty(axes + LANES)
        s_inv_theta2 = np.empty(axes + LANES)
        s_coulomb = np.empty(axes + LANES)
        s_static = np.empty(axes + LANES)
        s_decay = np.empty(axes + LANES)
        s_lag = np.empty(axes + LANES)
        # One trial's vectors as the controllers take them (rows of the block's arrays passed
        # as views would have their reference counts updated on every call).
        xd = np.empty(3)
        vd = np.empty(3)
        ad = np.empty(3)
        position = np.empty(3)
        velocity_row = np.empty(3)
        integral_row = np.empty(3)
        command_row = np.empty(3)
        estimates_row = np.empty((3, 3))
        scratch_lag = np.empty((3, 4))
        # Each stage below loops over every axis of the block: the iterations are independent,
        # so the CPU overlaps them (or they vectorise), where a trial's sample alone is one
        # long chain of dependent operations.
        for k in range(k_start, k_stop):
            for a in range(3):
                xd[a] = xd_mm[k, a]
                vd[a] = vd_mm_s[k, a]
                ad[a] = ad_mm_s2[k, a]
            for j in range(m):
                for a in range(3):
                    desired[3 * j + a] = xd[a]
                    if use_feed:
                        feed[3 * j + a] = ad[a]
            # Encoder and velocity estimate.
            if k > 0:
                if noisy:
                    for j in range(m):
                        for a in range(3):
                            c = 3 * j + a
                            measured[c] = encoder(x[c] + noise_mm[k - noise_first_k, first + j, a], count)
                else:
                    for c in range(axes):
                        measured[c] = encoder(x[c], count)
            if true_velocity:
                for c in range(axes):
                    velocity[c] = v[c]
            else:
                for c in range(axes):
                    vel, pos = estimate_axis(
                        estimator_kind,
                        est_position[c],
                        est_velocity[c],
                        measured[c],
                        dt,
                        blend,
                        w2,
                        position_gain,
                        feed[c],
                    )
                    est_position[c] = pos
                    est_velocity[c] = vel
                    velocity[c] = vel
            # The controller, a trial at a time (its axes are coupled).
            for j in range(m):
                for a in range(3):
                    position[a] = measured[3 * j + a]
                    velocity_row[a] = velocity[3 * j + a]
                if adaptive:
                    for a in range(3):
                        for c in range(3):
                            estimates_row[a, c] = estimates[9 * j + 3 * a + c]
                    adaptive_trial(
                        position,
                        velocity_row,
                        xd,
                        vd,
                        ad,
                        estimates_row,
                        params,
                        robust,
                        projection,
                        limit,
                        dt,
                        command_row,
                        estimates_row,
                    )
                    for a in range(3):
                        for c in range(3):
                            estimates[9 * j + 3 * a + c] = estimates_row[a, c]
                else:
                    for a in range(3):
                        integral_row[a] = integral[3 * j + a]
                    pid_trial(
                        position, velocity_row, xd, vd, integral_row, params, limit, dt, command_row, integral_row
                    )
                    for a in range(3):
                        integral[3 * j + a] = integral_row[a]
                for a in range(3):
                    command[3 * j + a] = command_row[a]
            # DAC, errors, metrics.
            for c in range(axes):
                drive[c] = dac(command[c], dac_limit, dac_step)
                tracking[c] = desired[c] - measured[c]
            for j in range(m):
                c = 3 * j
                mean = (tracking[c] + tracking[c + 1] + tracking[c + 2]) * (1.0 / 3.0)
                sync[c] = tracking[c] - mean
                sync[c + 1] = tracking[c + 1] - mean
                sync[c + 2] = tracking[c + 2] - mean
            add_samples_flat(sums, tracking, sync, drive, command, limit)
            if adaptive:
                add_estimates_flat(lowest, highest, estimates, k == 0)
            for j in range(min(m, recorded - first)):
                i = first + j
                for a in range(3):
                    c = 3 * j + a
                    traces[T_MEASURED, i, k, a] = measured[c]
                    traces[T_TRUE, i, k, a] = x[c]
                    traces[T_VELOCITY, i, k, a] = velocity[c]
                    traces[T_TRACKING, i, k, a] = tracking[c]
                    traces[T_SYNC, i, k, a] = sync[c]
                    traces[T_DRIVE, i, k, a] = drive[c]
                if adaptive:
                    for a in range(3):
                        for c in range(3):
                            estimate_traces[i, k, a, c] = estimates[9 * j + 3 * a + c]
            # The plant: the lag's constants (when θ1, θ2 moved), then each axis stuck, solved
            # exactly or left to the friction sub-steps.
            for j in range(m):
                for a in range(3):
                    c = 3 * j + a
                    t1 = truth[first + j, 0, a] * scale1[k, a]
                    t2 = truth[first + j, 1, a] * scale2[k, a]
                    if t1 != theta1_seen[c] or t2 != theta2_seen[c]:
                        theta1_seen[c] = t1
                        theta2_seen[c] = t2
                        lag_constants(dt, substeps, t1 / t2, scratch_lag, a)
                        decay[c] = scratch_lag[a, 0]
                        lag_s[c] = scratch_lag[a, 1]
                        sub_decay[c] = scratch_lag[a, 2]
                        sub_lag_s[c] = scratch_lag[a, 3]
                        inv_theta2[c] = 1.0 / t2
                    net_drive[c] = drive[c] - disturbance_v[k, a]
            for c in range(axes):
                xa, va, what = lag_sample(
                    x[c], v[c], net_drive[c], inv_theta2[c], coulomb[c], static[c], decay[c], lag_s[c], dt, fast
                )
                x[c] = xa
                v[c] = va
                done[c] = what
            n_slow = 0
            for c in range(axes):
                slow[n_slow] = c
                n_slow += 1 if done[c] == SLOW else 0
            if n_slow == 0:
                continue
            # The slow axes side by side, gathered into arrays of their own: the loop over them
            # vectorises (exp included).
            for s in range(n_slow):
                c = slow[s]
                sx[s] = x[c]
                sv[s] = v[c]
                su[s] = net_drive[c]
                s_inv_theta2[s] = inv_theta2[c]
                s_coulomb[s] = coulomb[c]
                s_static[s] = static[c]
                s_decay[s] = sub_decay[c]
                s_lag[s] = sub_lag_s[c]
            # Padded with axes at rest under no drive and no friction (which stay put) to whole
            # vectors, so that no slow axis is left to the loop's scalar remainder.
            lanes = -(-n_slow // LANES) * LANES
            for s in range(n_slow, lanes):
                sx[s] = 0.0
                sv[s] = 0.0
                su[s] = 0.0
                s_inv_theta2[s] = 0.0
                s_coulomb[s] = 0.0
                s_static[s] = 0.0
                s_decay[s] = 0.0
                s_lag[s] = 0.0
            for _ in range(substeps):
                for s in range(lanes):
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
                x[slow[s]] = sx[s]
                v[slow[s]] = sv[s]
        put_rows(x_mm, first, x)
        put_rows(v_mm_s, first, v)
        put_rows(measured_mm, first, measured)
        put_rows(est_position_mm, first, est_position)
        put_rows(est_velocity_mm_s, first, est_velocity)
        put_rows(integral_mm_s, first, integral)
        put_rows(theta, first, estimates)
        put_rows(est_min, first, lowest)
        put_rows(est_max, first, highest)
        for j in range(m):
            for a in range(3):
                for r in range(N_ROWS):
                    acc[first + j, r, a] = sums[r, 3 * j + a]
        if k_stop > k_start:
            put_rows(last_tracking_mm, first, tracking)
            put_rows(last_sync_mm, first, sync)
