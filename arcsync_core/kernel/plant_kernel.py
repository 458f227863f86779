"""The plant's period in compiled code: one axis's exact lag solution and friction sub-steps,
the DAC and the encoder (the models of :mod:`arcsync_core.plant`, which calls these).

Per axis: θ1 ẍ + θ2 ẋ + F(ẋ, v) = u with u the DAC output less the disturbance [V], x [mm],
ẋ [mm/s], τ = θ1/θ2 [s].  Arrays are ``(n_trials, 3)``; scalars are per axis.
"""

from __future__ import annotations

import math

import numpy as np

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
def lag_decay(dt_s: float, tau_s: float) -> float:
    """exp(-dt/τ): how much of the velocity's distance to its terminal value is left after dt."""
    return math.exp(-dt_s / tau_s)


@compiled
def axis_step(
    x_mm: float,
    v_mm_s: float,
    u_v: float,
    tau_s: float,
    decay: float,
    inv_theta2: float,
    coulomb_v: float,
    static_v: float,
    dt_s: float,
    substeps: int,
    fast_mm_s: float,
    inv_vs2: float,
) -> tuple[float, float]:
    """One axis over one sample holding the net drive ``u_v``: (x [mm], ẋ [mm/s]) after it.

    ``decay`` is :func:`lag_decay` of (dt, τ) (the caller may keep it while τ does not change);
    ``fast_mm_s`` the speed above which Stribeck friction is negligible; ``inv_vs2`` is
    -1/v_s² [s²/mm²].  An axis stuck below breakaway stays stuck for the sample; one fast enough
    whose velocity keeps its sign sees constant Coulomb friction and is solved exactly; the rest
    are integrated in ``substeps`` sub-steps with friction held over each.
    """
    below_breakaway = abs(u_v) <= static_v
    if v_mm_s == 0.0 and below_breakaway:
        return x_mm, 0.0
    w = (u_v - sign(v_mm_s) * coulomb_v) * inv_theta2
    v_next = w + (v_mm_s - w) * decay
    if v_mm_s * v_next > 0.0 and abs(v_mm_s) > fast_mm_s and abs(v_next) > fast_mm_s:
        return x_mm + w * dt_s + (v_mm_s - w) * (tau_s * (1.0 - decay)), v_next
    return _substeps(x_mm, v_mm_s, u_v, tau_s, inv_theta2, coulomb_v, static_v, dt_s, substeps, inv_vs2)


@compiled
def _substeps(
    x: float,
    v: float,
    u: float,
    tau_s: float,
    inv_theta2: float,
    fc: float,
    fs: float,
    dt_s: float,
    substeps: int,
    inv_vs2: float,
) -> tuple[float, float]:
    """Integrate one axis over a sample in ``substeps`` sub-steps, friction held in each."""
    h = dt_s / substeps
    decay = math.exp(-h / tau_s)
    lag = tau_s * (1.0 - decay)
    dfs = fs - fc
    below_breakaway = abs(u) <= fs
    sign_u = sign(u)
    for _ in range(substeps):
        at_rest = v == 0.0
        # Friction opposes motion; at rest it opposes the drive, up to breakaway.
        direction = sign_u if at_rest else sign(v)
        friction = direction * (fc + dfs * math.exp((v * v) * inv_vs2))
        # Terminal velocity of the linear lag with friction held over the sub-step.
        w = 0.0 if (at_rest and below_breakaway) else (u - friction) * inv_theta2
        v_next = w + (v - w) * decay
        x = x + w * h + (v - w) * lag
        # Crossing zero velocity below breakaway: the axis sticks there.
        v = 0.0 if (v * v_next < 0.0 and below_breakaway) else v_next
    return x, v


@compiled
def plant_step_batch(
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    drive_v: FloatArray,
    disturbance_v: FloatArray,
    theta1: FloatArray,
    theta2: FloatArray,
    scale1: FloatArray,
    scale2: FloatArray,
    coulomb_v: FloatArray,
    static_v: FloatArray,
    dt_s: float,
    substeps: int,
    fast_mm_s: float,
    inv_vs2: float,
    out_x_mm: FloatArray,
    out_v_mm_s: FloatArray,
) -> None:
    """Every trial and axis over one sample: (n, 3) states, drives and truths; ``disturbance_v``,
    ``scale1`` and ``scale2`` (the load changes' multipliers of θ1, θ2) are (3,).  Writes the
    new state into ``out_*`` (which may be the inputs)."""
    for i in range(x_mm.shape[0]):
        for a in range(3):
            t1 = theta1[i, a] * scale1[a]
            t2 = theta2[i, a] * scale2[a]
            tau = t1 / t2
            x, v = axis_step(
                x_mm[i, a],
                v_mm_s[i, a],
                drive_v[i, a] - disturbance_v[a],
                tau,
                lag_decay(dt_s, tau),
                1.0 / t2,
                coulomb_v[i, a],
                static_v[i, a],
                dt_s,
                substeps,
                fast_mm_s,
                inv_vs2,
            )
            out_x_mm[i, a] = x
            out_v_mm_s[i, a] = v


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
    return math.floor(position_mm / count_mm) * count_mm
