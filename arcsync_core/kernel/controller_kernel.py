"""PID and AC/ARC in compiled code, one trial (three axes) per call (the laws of
:mod:`arcsync_core.controllers`, which calls these; arc-math.md).

Per-axis gains are packed as rows of one array so that a call passes few arguments:

* PID ``gains`` (4, 3): kp [V/mm], ki [V/(mm·s)], kd [V·s/mm], ks [V/mm].
* Adaptive ``gains`` (4, 3): K [V·s/mm], then θM_j²/(4 ε_j) for the regressor columns α, ẋ, 1
  (the robust term's weights, the quarter folded in); ``coupling`` (3, 3) C with
  C[i, j] = ks_j/3 − δ_ij (kp_j + ks_j), so that Z = ẋ_d − ẋ + (x − x_d) C and
  α = ẍ_d + (ẋ − ẋ_d) C; ``gamma``, ``theta_min``, ``theta_max`` (3 axes, 3 parameters θ1, θ2, d).

Saturation propagates NaN (a NaN command must reach the machine's interlock, not become ±limit).
"""

from __future__ import annotations

from arcsync_core.kernel.jit import compiled
from arcsync_core.kernel.plant_kernel import sign
from arcsync_core.kernel.types import FloatArray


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
    gains: FloatArray,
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
        raw = gains[0, a] * e + gains[1, a] * integral_mm_s[a] + gains[2, a] * de + gains[3, a] * (e - mean)
        command = saturate(raw, limit_v)
        winding = raw != command and sign(e) == sign(raw)
        out_integral_mm_s[a] = integral_mm_s[a] if winding else integral_mm_s[a] + dt_s * e
        out_command_v[a] = command


@compiled
def adaptive_trial(
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    xd_mm: FloatArray,
    vd_mm_s: FloatArray,
    ad_mm_s2: FloatArray,
    theta: FloatArray,
    gains: FloatArray,
    coupling: FloatArray,
    gamma: FloatArray,
    theta_min: FloatArray,
    theta_max: FloatArray,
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
        c0, c1, c2 = coupling[0, a], coupling[1, a], coupling[2, a]
        z = (vd_mm_s[a] - v_mm_s[a]) + (ex0 * c0 + ex1 * c1 + ex2 * c2)
        alpha = ad_mm_s2[a] + (ev0 * c0 + ev1 * c1 + ev2 * c2)
        v = v_mm_s[a]
        t1, t2, d = theta[a, 0], theta[a, 1], theta[a, 2]
        raw = t1 * alpha
        raw += t2 * v
        raw += d
        raw += gains[0, a] * z
        if robust:
            h_quarter = gains[1, a] * alpha * alpha
            h_quarter += gains[2, a] * v * v
            h_quarter += gains[3, a]
            raw += h_quarter * z
        command = saturate(raw, limit_v)
        rate = (dt_s * z) * (1.0 if raw == command else 0.0)
        u1 = t1 + gamma[a, 0] * rate * alpha
        u2 = t2 + gamma[a, 1] * rate * v
        u3 = d + gamma[a, 2] * rate
        if projection:
            u1 = min(max(u1, theta_min[a, 0]), theta_max[a, 0]) if u1 == u1 else u1
            u2 = min(max(u2, theta_min[a, 1]), theta_max[a, 1]) if u2 == u2 else u2
            u3 = min(max(u3, theta_min[a, 2]), theta_max[a, 2]) if u3 == u3 else u3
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
    gains: FloatArray,
    limit_v: float,
    dt_s: float,
    out_command_v: FloatArray,
    out_integral_mm_s: FloatArray,
) -> None:
    """:func:`pid_trial` over (n, 3) trials; the reference is (n, 3) or (1, 3) (shared)."""
    shared = xd_mm.shape[0] == 1
    for i in range(x_mm.shape[0]):
        r = 0 if shared else i
        pid_trial(
            x_mm[i],
            v_mm_s[i],
            xd_mm[r],
            vd_mm_s[r],
            integral_mm_s[i],
            gains,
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
    gains: FloatArray,
    coupling: FloatArray,
    gamma: FloatArray,
    theta_min: FloatArray,
    theta_max: FloatArray,
    robust: bool,
    projection: bool,
    limit_v: float,
    dt_s: float,
    out_command_v: FloatArray,
    out_theta: FloatArray,
) -> None:
    """:func:`adaptive_trial` over (n, 3) trials, ``theta`` (n, 3, 3); the reference is (n, 3)
    or (1, 3) (shared)."""
    shared = xd_mm.shape[0] == 1
    for i in range(x_mm.shape[0]):
        r = 0 if shared else i
        adaptive_trial(
            x_mm[i],
            v_mm_s[i],
            xd_mm[r],
            vd_mm_s[r],
            ad_mm_s2[r],
            theta[i],
            gains,
            coupling,
            gamma,
            theta_min,
            theta_max,
            robust,
            projection,
            limit_v,
            dt_s,
            out_command_v[i],
            out_theta[i],
        )
