"""PID and AC/ARC in compiled code, one trial (three axes) per call (the laws of
:mod:`arcsync_core.controllers`, which calls these; arc-math.md).

A controller's gains are packed per axis (columns) into one ``params`` array of
:data:`N_PARAMS` rows, so that a call passes few arguments:

* PID: rows ``KP`` [V/mm], ``KI`` [V/(mm·s)], ``KD`` [V·s/mm], ``KS`` [V/mm].
* AC/ARC: row ``K`` [V·s/mm]; rows ``ROBUST`` + j the robust term's weights θM_j²/(4 ε_j) of
  the regressor columns α, ẋ, 1 (the quarter folded in); rows ``COUPLING`` + i the coupling C
  with C[i, j] = ks_j/3 − δ_ij (kp_j + ks_j), so that Z = ẋ_d − ẋ + (x − x_d) C and
  α = ẍ_d + (ẋ − ẋ_d) C; rows ``GAMMA`` + j, ``THETA_MIN`` + j, ``THETA_MAX`` + j: γ and the box
  of parameter j (θ1, θ2, d) per axis.

Saturation propagates NaN (a NaN command must reach the machine's interlock, not become ±limit).
"""

from __future__ import annotations

from arcsync_core.kernel.jit import compiled
from arcsync_core.kernel.plant_kernel import sign
from arcsync_core.kernel.types import FloatArray

KP, KI, KD, KS = range(4)
K = 0
ROBUST = 1
COUPLING = 4
GAMMA = 7
THETA_MIN = 10
THETA_MAX = 13
N_PARAMS = 16


@compiled
def saturate(x: float, limit: float) -> float:
    """x clipped to ±limit; NaN stays NaN."""
    if x < -limit:
        return -limit
    if x > limit:
        return limit
    return x


@compiled
def pid_trial(
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    xd_mm: FloatArray,
    vd_mm_s: FloatArray,
    integral_mm_s: FloatArray,
    params: FloatArray,
    limit_v: float,
    dt_s: float,
    out_command_v: FloatArray,
    out_integral_mm_s: FloatArray,
) -> None:
    """PID on one trial's (3,) vectors: v = kp e + ki ∫e + kd ė + ks es, saturated; the integral
    holds where saturation and the error agree in sign (conditional integration).
    ``out_integral_mm_s`` may be ``integral_mm_s``."""
    e0 = xd_mm[0] - x_mm[0]
    e1 = xd_mm[1] - x_mm[1]
    e2 = xd_mm[2] - x_mm[2]
    mean = (e0 + e1 + e2) * (1.0 / 3.0)
    for a in range(3):
        e = xd_mm[a] - x_mm[a]
        de = vd_mm_s[a] - v_mm_s[a]
        raw = params[KP, a] * e + params[KI, a] * integral_mm_s[a] + params[KD, a] * de + params[KS, a] * (e - mean)
        command = saturate(raw, limit_v)
        winding = raw != command and sign(e) == sign(raw)
        out_integral_mm_s[a] = integral_mm_s[a] if winding else integral_mm_s[a] + dt_s * e
        out_command_v[a] = command


@compiled
def _clip_to_box(x: float, lower: float, upper: float) -> float:
    """x clipped into [lower, upper]; NaN stays NaN."""
    if x != x:
        return x
    return min(max(x, lower), upper)


@compiled
def adaptive_trial(
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    xd_mm: FloatArray,
    vd_mm_s: FloatArray,
    ad_mm_s2: FloatArray,
    theta: FloatArray,
    params: FloatArray,
    robust: bool,
    projection: bool,
    limit_v: float,
    dt_s: float,
    out_command_v: FloatArray,
    out_theta: FloatArray,
) -> None:
    """AC (``robust``, ``projection`` off) or ARC on one trial: (3,) vectors, ``theta`` (3, 3).

    v = θ̂1 α + θ̂2 ẋ + d̂ + K Z (+ h/4 · Z), saturated; θ̂ += γ ⊙ Ts Z φ with φ = (α, ẋ, 1), not
    on an axis whose command saturated (the plant did not get it), clipped into the box with
    ``projection`` (the discrete eq. 18).  ``out_theta`` may be ``theta`` (each axis reads its
    own row before writing it).
    """
    ex0 = x_mm[0] - xd_mm[0]
    ex1 = x_mm[1] - xd_mm[1]
    ex2 = x_mm[2] - xd_mm[2]
    ev0 = v_mm_s[0] - vd_mm_s[0]
    ev1 = v_mm_s[1] - vd_mm_s[1]
    ev2 = v_mm_s[2] - vd_mm_s[2]
    for a in range(3):
        c0, c1, c2 = params[COUPLING, a], params[COUPLING + 1, a], params[COUPLING + 2, a]
        z = (vd_mm_s[a] - v_mm_s[a]) + (ex0 * c0 + ex1 * c1 + ex2 * c2)
        alpha = ad_mm_s2[a] + (ev0 * c0 + ev1 * c1 + ev2 * c2)
        v = v_mm_s[a]
        t1, t2, d = theta[a, 0], theta[a, 1], theta[a, 2]
        raw = t1 * alpha
        raw += t2 * v
        raw += d
        raw += params[K, a] * z
        if robust:
            h_quarter = params[ROBUST, a] * alpha * alpha
            h_quarter += params[ROBUST + 1, a] * v * v
            h_quarter += params[ROBUST + 2, a]
            raw += h_quarter * z
        command = saturate(raw, limit_v)
        rate = (dt_s * z) * (1.0 if raw == command else 0.0)
        u1 = t1 + params[GAMMA, a] * rate * alpha
        u2 = t2 + params[GAMMA + 1, a] * rate * v
        u3 = d + params[GAMMA + 2, a] * rate
        if projection:
            u1 = _clip_to_box(u1, params[THETA_MIN, a], params[THETA_MAX, a])
            u2 = _clip_to_box(u2, params[THETA_MIN + 1, a], params[THETA_MAX + 1, a])
            u3 = _clip_to_box(u3, params[THETA_MIN + 2, a], params[THETA_MAX + 2, a])
        out_theta[a, 0] = u1
        out_theta[a, 1] = u2
        out_theta[a, 2] = u3
        out_command_v[a] = command


@compiled
def pid_batch(
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    xd_mm: FloatArray,
    vd_mm_s: FloatArray,
    integral_mm_s: FloatArray,
    params: FloatArray,
    limit_v: float,
    dt_s: float,
    out_command_v: FloatArray,
    out_integral_mm_s: FloatArray,
) -> None:
    """:func:`pid_trial` over (n, 3) trials that all follow one reference, ``xd_mm`` and
    ``vd_mm_s`` (3,), as the live loop does (callers with a reference per trial step the trials
    one at a time)."""
    for i in range(x_mm.shape[0]):
        pid_trial(
            x_mm[i],
            v_mm_s[i],
            xd_mm,
            vd_mm_s,
            integral_mm_s[i],
            params,
            limit_v,
            dt_s,
            out_command_v[i],
            out_integral_mm_s[i],
        )


@compiled
def adaptive_batch(
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    xd_mm: FloatArray,
    vd_mm_s: FloatArray,
    ad_mm_s2: FloatArray,
    theta: FloatArray,
    params: FloatArray,
    robust: bool,
    projection: bool,
    limit_v: float,
    dt_s: float,
    out_command_v: FloatArray,
    out_theta: FloatArray,
) -> None:
    """:func:`adaptive_trial` over (n, 3) trials, ``theta`` (n, 3, 3), that all follow one
    reference (each (3,)), as :func:`pid_batch`."""
    for i in range(x_mm.shape[0]):
        adaptive_trial(
            x_mm[i],
            v_mm_s[i],
            xd_mm,
            vd_mm_s,
            ad_mm_s2,
            theta[i],
            params,
            robust,
            projection,
            limit_v,
            dt_s,
            out_command_v[i],
            out_theta[i],
        )
