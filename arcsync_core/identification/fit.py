"""The fit: θ1, θ2, f₊, f₋ per axis from a recorded trace, by filtered least squares (see the package docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from arcsync_core.identification.model import N_AXES, BoolArray, FloatArray
from arcsync_core.identification.result import AxisFit, IdentificationResult

# The kernel h(u) = c (1 - u²)⁴ on |u| <= 1 (u = time / half-width), c so that ∫h = 1: smooth
# (C³ across its ends) so that h' and h'' sampled on the period grid are accurate filters, with
# a closed-form integral for the held command, and compact, so a window has a hard edge to mask.
_BUMP = Polynomial([1.0, 0.0, -1.0]) ** 4 * (315.0 / 256.0)
_BUMP_INTEGRAL = _BUMP.integ(lbnd=-1.0)
# Half-width of the narrow central difference used only to tell slow samples from fast ones.
_SPEED_HALF_SPAN = 5


@dataclass(frozen=True)
class _Kernels:
    """Discrete filters on offsets m = -reach..reach (sample j uses input j - m)."""

    reach: int
    command: FloatArray  # ∫ h over each period a command was held: filtered command
    velocity: FloatArray  # h' sampled: filtered velocity from position
    acceleration: FloatArray  # h'' sampled: filtered acceleration from position


def _kernels(half_width_s: float, sample_period_s: float, command_delay_s: float) -> _Kernels:
    w, ts = half_width_s, sample_period_s
    reach = math.ceil(w / ts) + 1
    m = np.arange(-reach, reach + 1, dtype=np.float64)
    u = m * ts / w
    inside = np.abs(u) < 1.0
    d1 = _BUMP.deriv(1)
    d2 = _BUMP.deriv(2)
    velocity = np.where(inside, d1(u), 0.0) * ts / w**2
    acceleration = np.where(inside, d2(u), 0.0) * ts / w**3
    # Sampled, h'' does not sum to exactly 0 (its fourth derivative jumps at the ends); the
    # residue, ~1e-6 of its scale, times a position of 100 mm is a real acceleration error, so
    # project it out along the (smooth, even) kernel itself.  Then normalise the derivatives so
    # that they differentiate a line (velocity) and a parabola (acceleration) exactly.
    smooth = np.where(inside, _BUMP(u), 0.0)
    acceleration -= float(np.sum(acceleration)) * smooth / float(np.sum(smooth))
    lag_s = m * ts
    velocity /= float(np.sum(velocity * -lag_s))
    acceleration /= float(np.sum(acceleration * lag_s**2 / 2.0))

    def cumulative(time_s: FloatArray) -> FloatArray:
        uu = np.clip(time_s / w, -1.0, 1.0)
        out: FloatArray = _BUMP_INTEGRAL(uu)
        return out

    # Command k = j - m was held over s in [t_k + delay, t_k + delay + Ts), where the lag t_j - s
    # runs from m Ts - delay - Ts to m Ts - delay: its weight is h integrated over that lag.
    command = cumulative(lag_s - command_delay_s) - cumulative(lag_s - command_delay_s - ts)
    return _Kernels(reach, command, velocity, acceleration)


def _filter(kernel: FloatArray, reach: int, signal: FloatArray) -> FloatArray:
    """y_j = Σ_m kernel[m] signal[j - m] for each column; NaN where the window leaves the trace."""
    n = signal.shape[0]
    out = np.full(signal.shape, np.nan)
    for col in range(signal.shape[1]):
        full = np.convolve(signal[:, col], kernel, mode="full")
        # full[i] = Σ_p kernel[p] signal[i - p] with p = m + reach, so y_j = full[j + reach].
        out[reach : n - reach, col] = full[2 * reach : n]
    return out


def _dilate(bad: BoolArray, radius: int) -> BoolArray:
    """True where any sample within ``radius`` of it (either side) is bad, per column."""
    n = bad.shape[0]
    padded = np.zeros((n + 2 * radius + 1, bad.shape[1]), dtype=np.int64)
    padded[radius + 1 : radius + 1 + n] = bad
    counts = np.cumsum(padded, axis=0)
    # Bad count over [j - radius, j + radius] from the prefix sums.
    window = counts[2 * radius + 1 :] - counts[:n]
    out: BoolArray = window > 0
    return out


def _hac_covariance(x: FloatArray, residual: FloatArray, index: NDArray[np.int64], lags: int) -> FloatArray:
    """Newey-West covariance of OLS estimates with Bartlett weights over ``lags`` samples.

    ``x`` (k, p) regressors and ``residual`` (k,) of the kept samples, ``index`` (k,) their sample
    numbers: lags are counted in samples, so gaps left by the mask stay gaps.
    """
    p = x.shape[1]
    n = int(index[-1]) + 1
    scores = np.zeros((n, p))
    scores[index] = x * residual[:, None]
    meat = scores.T @ scores
    for lag in range(1, lags + 1):
        gamma = scores[lag:].T @ scores[:-lag]
        meat += (1.0 - lag / (lags + 1)) * (gamma + gamma.T)
    bread = np.linalg.inv(x.T @ x)
    out: FloatArray = bread @ meat @ bread
    return out


def _check_trace(t_s: object, position_mm: object, command_v: object) -> tuple[FloatArray, FloatArray, FloatArray]:
    t = np.asarray(t_s, dtype=np.float64)
    x = np.asarray(position_mm, dtype=np.float64)
    v = np.asarray(command_v, dtype=np.float64)
    if t.ndim != 1:
        raise ParameterError(f"t_s: expected shape (n,), got {t.shape}")
    n = t.shape[0]
    for name, arr in (("position_mm", x), ("command_v", v)):
        if arr.shape != (n, N_AXES):
            raise ParameterError(f"{name}: expected shape ({n}, {N_AXES}) (samples, axes), got {arr.shape}")
    bad_t = np.flatnonzero(~np.isfinite(t))
    if bad_t.size:
        raise ParameterError(f"t_s: {bad_t.size} non-finite values, the first at sample {bad_t[0]}: {t[bad_t[0]]}")
    for name, arr in (("position_mm", x), ("command_v", v)):
        for axis in range(N_AXES):
            bad = np.flatnonzero(~np.isfinite(arr[:, axis]))
            if bad.size:
                k = int(bad[0])
                raise ParameterError(
                    f"{name} axis {axis}: {bad.size} non-finite values, the first {arr[k, axis]} at sample {k} "
                    f"(t = {t[k]:g} s)"
                )
    return t, x, v


def fit_trace(
    t_s: object,
    position_mm: object,
    command_v: object,
    *,
    command_limit_v: float = 10.0,
    min_speed_mm_s: float = 8.0,
    filter_half_width_s: float = 0.03,
    command_delay_s: float = 0.0,
    max_saturated_fraction: float = 0.5,
) -> IdentificationResult:
    """Fit θ1, θ2, f₊, f₋ per axis to a recorded trace; see the module docstring for the method.

    ``t_s`` (n,) [s], uniformly sampled; ``position_mm`` (n, 3) the encoder's readings [mm] at
    those instants; ``command_v`` (n, 3) [V] the command written after each reading and held
    until the next (``command_delay_s`` [s] later on hardware that applies it late).  Samples
    whose filter window holds a speed below ``min_speed_mm_s`` [mm/s] or a command within 0.1 %
    of ``command_limit_v`` [V] are not used.  ``filter_half_width_s`` [s] is W.

    Raises :class:`ParameterError` naming the problem, the axis and the value for a trace that
    cannot identify the model: wrong shapes, NaN/inf, too short, uneven sampling, saturated more
    than ``max_saturated_fraction`` of the time, an axis that never moves or moves one way only,
    or estimates of θ1, θ2 that are not positive.
    """
    t, x, v = _check_trace(t_s, position_mm, command_v)
    for name, value in (
        ("command_limit_v", command_limit_v),
        ("min_speed_mm_s", min_speed_mm_s),
        ("filter_half_width_s", filter_half_width_s),
    ):
        if not (math.isfinite(value) and value > 0):
            raise ParameterError(f"{name}: {value} must be finite and > 0")
    if not 0 < max_saturated_fraction <= 1:
        raise ParameterError(f"max_saturated_fraction: {max_saturated_fraction} must be in (0, 1]")
    n = t.shape[0]
    if n < 3:
        raise ParameterError(f"trace: {n} samples is too short to have a sample period")
    dt = np.diff(t)
    ts = float(np.median(dt))
    if not ts > 0:
        raise ParameterError(f"t_s: the median sample period {ts} s must be > 0 (time must increase)")
    uneven = np.flatnonzero(np.abs(dt - ts) > 1e-3 * ts)
    if uneven.size:
        k = int(uneven[0])
        raise ParameterError(
            f"t_s: sampling must be uniform: period {dt[k]:g} s at sample {k + 1} (t = {t[k + 1]:g} s) "
            f"against the median {ts:g} s"
        )
    # A relative slack: the median of float time stamps differs from the nominal period in the
    # last bits, and "one period late" must not be refused for that.
    if not (math.isfinite(command_delay_s) and 0 <= command_delay_s <= ts * (1 + 1e-6)):
        raise ParameterError(f"command_delay_s: {command_delay_s} must be in [0, the sample period {ts:g} s]")
    command_delay_s = min(command_delay_s, ts)
    if filter_half_width_s < 4 * ts:
        raise ParameterError(
            f"filter_half_width_s: {filter_half_width_s:g} s must be at least 4 sample periods ({4 * ts:g} s)"
        )
    kernels = _kernels(filter_half_width_s, ts, command_delay_s)
    reach = kernels.reach
    window = 2 * reach + 1
    min_samples = 10 * window
    if n < min_samples:
        raise ParameterError(
            f"trace: {n} samples ({n * ts:.3g} s) is too short: the fit needs at least {min_samples} samples "
            f"({min_samples * ts:.3g} s), ten filter windows of {window} samples"
        )

    saturated = np.abs(v) >= (1.0 - 1e-3) * command_limit_v
    for axis in range(N_AXES):
        fraction = float(np.mean(saturated[:, axis]))
        if fraction > max_saturated_fraction:
            raise ParameterError(
                f"axis {axis}: the command is saturated at ±{command_limit_v:g} V in {100 * fraction:.1f} % of the "
                f"samples (at most {100 * max_saturated_fraction:.0f} % allowed)"
            )

    # Speed for the mask only: a central difference over ±5 periods (one count is then well
    # under the threshold), shifted so that it is centred on its sample.
    h = _SPEED_HALF_SPAN
    speed = np.full(x.shape, np.nan)
    speed[h : n - h] = (x[2 * h :] - x[: n - 2 * h]) / (2 * h * ts)
    direction = np.sign(np.nan_to_num(speed))
    slow = ~(np.abs(np.nan_to_num(speed)) >= min_speed_mm_s)
    # A window is kept when no sample in it (and in the stencil of its speeds) is slow or
    # saturated, so the friction inside it is one constant and the plant got what was logged.
    radius = reach + h + 1
    excluded = _dilate(slow | saturated, radius)
    excluded[:radius] = True
    excluded[n - radius :] = True
    positive = (~excluded) & (direction > 0)
    negative = (~excluded) & (direction < 0)
    # A reversal inside a window passes through slow samples (at any physical acceleration), so
    # such a window is already out.

    y = _filter(kernels.command, reach, v)
    vel = _filter(kernels.velocity, reach, x)
    acc = _filter(kernels.acceleration, reach, x)

    fits = []
    for axis in range(N_AXES):
        fast = int(np.count_nonzero(~slow[:, axis]))
        span_mm = float(np.ptp(x[:, axis]))
        if fast == 0:
            peak = float(np.nanmax(np.abs(speed[:, axis])))
            raise ParameterError(
                f"axis {axis} never moves faster than min_speed_mm_s {min_speed_mm_s:g} mm/s: position spans "
                f"{span_mm:g} mm, peak speed {peak:.3g} mm/s"
            )
        n_pos = int(np.count_nonzero(positive[:, axis]))
        n_neg = int(np.count_nonzero(negative[:, axis]))
        for label, count in (("positive", n_pos), ("negative", n_neg)):
            if count < 2 * window:
                raise ParameterError(
                    f"axis {axis}: only {count} usable samples moving in the {label} direction (at least {2 * window} "
                    f"needed, faster than {min_speed_mm_s:g} mm/s, unsaturated): excite both directions"
                )
        used = positive[:, axis] | negative[:, axis]
        index = np.flatnonzero(used)
        regressors = np.column_stack(
            (
                acc[index, axis],
                vel[index, axis],
                positive[index, axis].astype(np.float64),
                -negative[index, axis].astype(np.float64),
            )
        )
        target = y[index, axis]
        # Scale columns before solving: θ1's column is ~1e4 times θ2's in these units.
        scale = np.sqrt(np.mean(regressors**2, axis=0))
        if np.any(scale == 0):
            raise ParameterError(f"axis {axis}: acceleration is identically zero in the kept samples")
        solution, *_ = np.linalg.lstsq(regressors / scale, target, rcond=None)
        estimates = solution / scale
        residual = target - regressors @ estimates
        spread = float(np.std(target))
        nrmse = float(np.sqrt(np.mean(residual**2)) / spread) if spread > 0 else math.inf
        cov_scaled = _hac_covariance(regressors / scale, residual, index, window)
        covariance = cov_scaled / np.outer(scale, scale)
        fit = AxisFit(
            axis,
            float(estimates[0]),
            float(estimates[1]),
            float(estimates[2]),
            float(estimates[3]),
            covariance,
            nrmse,
            int(index.size),
            n_pos,
            n_neg,
        )
        for j, name in ((0, "theta1_v_s2_mm"), (1, "theta2_v_s_mm")):
            if not estimates[j] > 0:
                raise ParameterError(
                    f"axis {axis}: fitted {name} = {estimates[j]:.4g} ± {fit.standard_errors[j]:.2g} is not > 0: "
                    "the trace does not excite the axis enough to identify it"
                )
        fits.append(fit)
    return IdentificationResult(
        tuple(fits), ts, float(t[-1] - t[0] + ts), filter_half_width_s, min_speed_mm_s, command_limit_v
    )
