"""The plant's period in compiled code: one axis's exact lag solution and friction sub-steps,
the DAC and the encoder (the models of :mod:`arcsync_core.plant`, which calls these).

Per axis: θ1 ẍ + θ2 ẋ + F(ẋ, v) = u with u the DAC output less the disturbance [V], x [mm],
ẋ [mm/s], τ = θ1/θ2 [s].  Arrays are ``(n_trials, 3)``; scalars are per axis.
"""

from __future__ import annotations

import math

import numpy as np

from arcsync_core.kernel.exp_kernel import exp_nonpositive
from arcsync_core.kernel.jit import compiled
from arcsync_core.kernel.types import FloatArray

STRIBECK_NEGLIGIBLE = 4.0
"""Beyond this many Stribeck velocities the Stribeck term is below exp(-16) of its peak."""


@compiled
def sign(x: float) -> float:
    """numpy's sign of one float: -1, 0 or 1, NaN for NaN (a signed zero stays itself)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x


@compiled
def lag_constants(dt_s: float, substeps: int, tau_s: float, out: FloatArray, a: int) -> None:
    """What axis ``a``'s step needs of τ [s], into row ``a`` of ``out`` (3, 4): the decay
    exp(−dt/τ) and the lag τ(1 − decay) [s] over a whole sample, the same over one sub-step of
    dt/substeps.  Callers keep them while τ does not change (it moves only with a load change).
    (The row is indexed, not passed as a view, whose reference count would cost more.)"""
    decay = math.exp(-dt_s / tau_s)
    out[a, 0] = decay
    out[a, 1] = tau_s * (1.0 - decay)
    sub_decay = math.exp(-(dt_s / substeps) / tau_s)
    out[a, 2] = sub_decay
    out[a, 3] = tau_s * (1.0 - sub_decay)


STUCK, SOLVED, SLOW = range(3)
"""What :func:`lag_sample` did with an axis: left it stuck, solved it exactly, or left it to
the friction sub-steps."""


@compiled
def lag_sample(
    x_mm: float,
    v_mm_s: float,
    u_v: float,
    inv_theta2: float,
    coulomb_v: float,
    static_v: float,
    decay: float,
    lag_s: float,
    dt_s: float,
    fast_mm_s: float,
) -> tuple[float, float, int]:
    """One axis over a whole sample where that can be done in one go: (x [mm], ẋ [mm/s], what
    was done, :data:`STUCK` / :data:`SOLVED` / :data:`SLOW`).  ``decay`` and ``lag_s`` are the
    sample's lag constants (:func:`lag_constants`, columns 0 and 1).

    An axis at rest below breakaway stays stuck; one fast enough whose velocity keeps its sign
    sees constant Coulomb friction and is solved exactly (the lag's closed form); any other is
    returned unchanged as SLOW, for :func:`friction_substep`."""
    if v_mm_s == 0.0 and abs(u_v) <= static_v:
        return x_mm, v_mm_s, STUCK
    w = (u_v - sign(v_mm_s) * coulomb_v) * inv_theta2
    v_next = w + (v_mm_s - w) * decay
    if v_mm_s * v_next > 0.0 and abs(v_mm_s) > fast_mm_s and abs(v_next) > fast_mm_s:
        return x_mm + w * dt_s + (v_mm_s - w) * lag_s, v_next, SOLVED
    return x_mm, v_mm_s, SLOW


@compiled
def friction_substep(
    x_mm: float,
    v_mm_s: float,
    u_v: float,
    inv_theta2: float,
    coulomb_v: float,
    static_v: float,
    sub_decay: float,
    sub_lag_s: float,
    h_s: float,
    inv_vs2: float,
) -> tuple[float, float]:
    """One axis over one friction sub-step of ``h_s`` [s] with friction held over it: (x [mm],
    ẋ [mm/s]); ``sub_decay`` and ``sub_lag_s`` are the sub-step's lag constants
    (:func:`lag_constants`, columns 2 and 3).

    Written without branches (every case computed, the result selected), so that a loop of it
    over many axes vectorises: at rest, friction opposes the drive with its static value
    (the Stribeck term's exp(0) is exactly 1); in motion it opposes the motion, with the
    Stribeck bump near rest.  An axis at rest below breakaway stays where it is, at rest."""
    below_breakaway = abs(u_v) <= static_v
    at_rest = v_mm_s == 0.0
    direction = sign(u_v) if at_rest else sign(v_mm_s)
    friction = direction * (coulomb_v + (static_v - coulomb_v) * exp_nonpositive((v_mm_s * v_mm_s) * inv_vs2))
    # Terminal velocity of the linear lag with friction held over the sub-step.
    w = (u_v - friction) * inv_theta2
    v_next = w + (v_mm_s - w) * sub_decay
    x_next = x_mm + w * h_s + (v_mm_s - w) * sub_lag_s
    # Crossing zero velocity below breakaway: the axis sticks there.
    v_next = 0.0 if (v_mm_s * v_next < 0.0 and below_breakaway) else v_next
    stuck = at_rest and below_breakaway
    return (x_mm if stuck else x_next), (v_mm_s if stuck else v_next)


@compiled
def trial_step(
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    u_v: FloatArray,
    lag: FloatArray,
    inv_theta2: FloatArray,
    coulomb_v: FloatArray,
    static_v: FloatArray,
    dt_s: float,
    substeps: int,
    fast_mm_s: float,
    inv_vs2: float,
    slow: FloatArray,
) -> None:
    """One trial's three axes over one sample holding the net drives ``u_v`` [V], in place on
    ``x_mm`` [mm] and ``v_mm_s`` [mm/s] (all (3,)); ``lag`` (3, 4) per axis from
    :func:`lag_constants`; ``slow`` (3,) is scratch space.

    Each axis is stuck, solved exactly, or slow (:func:`lag_sample`); the slow ones (slow,
    reversing, breaking away) are integrated in ``substeps`` sub-steps with friction held over
    each (:func:`friction_substep`).  The slow axes' sub-steps run side by side in one loop:
    each is a chain of dependent operations, and three independent chains keep the CPU busy
    where one would leave it waiting on the last result.
    """
    any_slow = False
    for a in range(3):
        x, v, done = lag_sample(
            x_mm[a], v_mm_s[a], u_v[a], inv_theta2[a], coulomb_v[a], static_v[a], lag[a, 0], lag[a, 1], dt_s, fast_mm_s
        )
        x_mm[a] = x
        v_mm_s[a] = v
        slow[a] = 1.0 if done == SLOW else 0.0
        any_slow = any_slow or done == SLOW
    if not any_slow:
        return
    h = dt_s / substeps
    for _ in range(substeps):
        for a in range(3):
            if slow[a] == 0.0:
                continue
            x, v = friction_substep(
                x_mm[a], v_mm_s[a], u_v[a], inv_theta2[a], coulomb_v[a], static_v[a], lag[a, 2], lag[a, 3], h, inv_vs2
            )
            x_mm[a] = x
            v_mm_s[a] = v


SUBSTEPS, FAST_MM_S, INV_VS2 = range(3)
"""Indices of the packed plant constants: sub-steps per sample, the speed above which Stribeck
friction is negligible [mm/s], −1/v_s² [s²/mm²]."""
THETA1, THETA2, COULOMB, STATIC = range(4)
"""Indices of a packed truth's rows: θ1 [V·s²/mm], θ2 [V·s/mm], Coulomb and static friction [V]."""


@compiled
def load_trial(
    i: int,
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    drive_v: FloatArray,
    disturbance_v: FloatArray,
    truth: FloatArray,
    scale1: FloatArray,
    scale2: FloatArray,
    dt_s: float,
    substeps: int,
    lag: FloatArray,
    inv_theta2: FloatArray,
    u: FloatArray,
    x: FloatArray,
    v: FloatArray,
) -> None:
    """What :func:`trial_step` needs of trial ``i`` (rows of the (n, 3) ``x_mm``, ``v_mm_s``,
    ``drive_v`` and of ``truth`` (n, 4, 3); ``disturbance_v``, ``scale1``, ``scale2`` (3,)), into
    arrays of its own: the lag's constants ``lag`` (3, 4) at θ1, θ2 scaled by the load changes,
    1/θ2 and the net drive u − w [V] (3,) each, the state ``x`` [mm] and ``v`` [mm/s] (3,)."""
    for a in range(3):
        t2 = truth[i, THETA2, a] * scale2[a]
        lag_constants(dt_s, substeps, (truth[i, THETA1, a] * scale1[a]) / t2, lag, a)
        inv_theta2[a] = 1.0 / t2
        u[a] = drive_v[i, a] - disturbance_v[a]
        x[a] = x_mm[i, a]
        v[a] = v_mm_s[i, a]


@compiled
def plant_step_batch(
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    drive_v: FloatArray,
    disturbance_v: FloatArray,
    truth: FloatArray,
    scale1: FloatArray,
    scale2: FloatArray,
    constants: FloatArray,
    dt_s: float,
    out_x_mm: FloatArray,
    out_v_mm_s: FloatArray,
) -> None:
    """Every trial and axis over one sample: (n, 3) states and drives, ``truth`` (n, 4, 3)
    packed per trial (``THETA1`` …), ``constants`` (3,) packed (``SUBSTEPS`` …);
    ``disturbance_v``, ``scale1`` and ``scale2`` (the load changes' multipliers of θ1, θ2) are
    (3,).  Writes the new state into ``out_*``."""
    substeps = int(constants[SUBSTEPS])
    lag = np.empty((3, 4))
    inv_theta2 = np.empty(3)
    u = np.empty(3)
    slow = np.empty(3)
    # One trial's rows copied into arrays of its own: a row passed as a view has its reference
    # count updated atomically on every call, which cost more than the step (measured: 1.7x).
    x = np.empty(3)
    v = np.empty(3)
    coulomb = np.empty(3)
    static = np.empty(3)
    for i in range(x_mm.shape[0]):
        load_trial(
            i, x_mm, v_mm_s, drive_v, disturbance_v, truth, scale1, scale2, dt_s, substeps, lag, inv_theta2, u, x, v
        )
        for a in range(3):
            coulomb[a] = truth[i, COULOMB, a]
            static[a] = truth[i, STATIC, a]
        trial_step(
            x, v, u, lag, inv_theta2, coulomb, static, dt_s, substeps, constants[FAST_MM_S], constants[INV_VS2], slow
        )
        for a in range(3):
            out_x_mm[i, a] = x[a]
            out_v_mm_s[i, a] = v[a]


@compiled
def dac(command_v: float, limit_v: float, step_v: float) -> float:
    """What the DAC puts out [V]: saturated to ±limit, then rounded (half to even) to its steps
    (``step_v`` 0: not quantised) and saturated again.  NaN passes through."""
    limited = command_v
    if limited < -limit_v:
        limited = -limit_v
    elif limited > limit_v:
        limited = limit_v
    if step_v == 0.0:
        return limited
    out: float = np.rint(limited / step_v) * step_v
    if out < -limit_v:
        return -limit_v
    if out > limit_v:
        return limit_v
    return out


@compiled
def dac_batch(command_v: FloatArray, limit_v: float, step_v: float, out_v: FloatArray) -> None:
    """:func:`dac` over (n, 3)."""
    for i in range(command_v.shape[0]):
        for a in range(3):
            out_v[i, a] = dac(command_v[i, a], limit_v, step_v)


@compiled
def encoder(position_mm: float, count_mm: float) -> float:
    """The encoder's reading of a (noisy) position [mm]: truncation to whole counts of
    ``count_mm`` (0: not quantised)."""
    if count_mm == 0.0:
        return position_mm
    reading: float = np.floor(position_mm / count_mm) * count_mm
    return reading
