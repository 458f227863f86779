"""System identification of the three axes: an excitation to run, and a fit of the recorded trace.

Model, per axis (arc-math.md; the plant of :mod:`arcsync_core.plant`):

    θ1 ẍ + θ2 ẋ + F(ẋ) = v,      F = +f₊ while ẋ > 0,  F = -f₋ while ẋ < 0

θ1 [V·s²/mm], θ2 [V·s/mm], Coulomb friction f₊, f₋ [V] per direction, command v [V], position x
[mm].  The paper's eq. (1) writes the same axis as K0 / (s (τ s + 1)) with K0 = 1/θ2 [mm/(V·s)]
and τ = θ1/θ2 [s] (:func:`paper_constants`).

Excitation (:class:`Excitation`, :func:`design_excitation`): a *position reference* for a
closed-loop runner (any of the controllers, e.g. the PID baseline, which needs no model), not an
open-loop voltage.  Open loop, an unknown θ2 and friction make the drift of the position
unbounded, so only feedback keeps the axes inside their soft limits.  Its velocity is a
back-and-forth at cruise speed V with smooth cosine reversals, the cruise rippled by a few
cosines (2-9 Hz) that swing the speed between V/2 and V:

* Cruising keeps |ẋ| far above the Stribeck velocity most of the time, so the samples kept for
  the fit see constant Coulomb friction, and stiction (which the fit cannot model) is confined
  to the short reversals, which are dropped.
* Both directions are travelled equally, so f₊ and f₋ are each fitted from half the trace.
* The speed swing between V/2 and V separates θ2 (slope of v against ẋ) from f (offset); the
  ripple and reversal accelerations, at and above the motor corner 1/(2πτ) ≈ 1.6-6 Hz, make
  θ1 ẍ a large part of the command so θ1 is well conditioned.
* Everything is smooth (acceleration continuous), so a tracking controller follows it with a
  small error and no command spikes; all axes get the same reference shape, so the
  synchronisation interlock (which compares axes) stays quiet.

Fit (:func:`fit_trace`): the equation is linear in the parameters, but differentiating a
quantised encoder twice is hopeless sample by sample.  Every term is passed through the same
smooth, compact, zero-phase kernel h (a (1-u²)⁴ bump of half-width W): the derivatives fall on
the kernel (L[ẋ] = h' ∗ x, L[ẍ] = h'' ∗ x) and the command, held by the DAC over each period, is
integrated exactly against h.  The filtered equation θ1 L[ẍ] + θ2 L[ẋ] + L[F] = L[v] then holds
with no lag between its terms, whatever W; W only trades quantisation noise against bandwidth.
Windows that contain a slow sample (|ẋ| below ``min_speed_mm_s``: stiction and Stribeck) or a
saturated command (the plant got the limit, not the logged command) are excluded, so inside each
kept window the friction regressor is exactly ±1.  Ordinary least squares gives the estimates;
the standard errors are Newey-West (HAC) because filtered residuals are correlated over a window.
They describe noise only: the encoder's quantisation error, which aliases to low frequencies at
speeds near a whole number of counts per period, and measurement noise fed back by the loop leave
biases of about 0.1-1 % in θ (a few mV in f) that the intervals do not cover; the margin of
:meth:`IdentificationResult.proposed_box` does.

Arrays: traces have samples first and axes last, shape (n, 3).  Nothing here reads a clock or a
file.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
N_AXES = 3
PARAMETERS = ("theta1_v_s2_mm", "theta2_v_s_mm", "coulomb_positive_v", "coulomb_negative_v")
# Two-sided 95 % quantile of the normal distribution: the HAC errors are asymptotic anyway.
Z95 = 1.959963984540054


def paper_constants(theta1_v_s2_mm: float, theta2_v_s_mm: float) -> tuple[float, float]:
    """(K0 [mm/(V·s)], τ [s]) of the paper's eq. (1), K0/(s(τs+1)), from θ1 and θ2 (both > 0)."""
    if not (theta1_v_s2_mm > 0 and theta2_v_s_mm > 0):
        raise ParameterError(f"theta1, theta2: {theta1_v_s2_mm}, {theta2_v_s_mm} must both be > 0")
    return 1.0 / theta2_v_s_mm, theta1_v_s2_mm / theta2_v_s_mm


def from_paper_constants(k0_mm_v_s: float, tau_s: float) -> tuple[float, float]:
    """(θ1 [V·s²/mm], θ2 [V·s/mm]) from the paper's K0 [mm/(V·s)] and τ [s]: θ1 = τ/K0, θ2 = 1/K0."""
    if not (k0_mm_v_s > 0 and tau_s > 0):
        raise ParameterError(f"k0, tau: {k0_mm_v_s}, {tau_s} must both be > 0")
    return tau_s / k0_mm_v_s, 1.0 / k0_mm_v_s


# --- excitation -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Excitation:
    """A back-and-forth position reference for every axis, starting and ending at rest.

    Per unit of ``speed_mm_s`` (V) the shape is: a ramp from rest to +V (``reversal_s``), then
    ``n_strokes`` cruises of ``cruise_s`` in alternating directions (+, -, +, ...) joined by
    reversals of ``reversal_s`` (v = ∓V cos(πτ/T)), then a ramp back to rest.  During a cruise
    the speed is V (1 - Σ_i A_i (1 - cos(2π k_i τ / cruise_s))), A = ``ripple_depth``,
    k = ``ripple_cycles``: whole cycles, so each cruise covers exactly V·cruise_s·(1 - ΣA).
    ``centre_mm`` (3,) is the middle of the cruises.  An even ``n_strokes`` ends where it began.
    """

    centre_mm: FloatArray
    speed_mm_s: float
    cruise_s: float
    reversal_s: float = 0.25
    n_strokes: int = 4
    ripple_cycles: tuple[int, ...] = (3, 6, 10)
    ripple_depth: tuple[float, ...] = (0.12, 0.08, 0.05)
    _segments: tuple[tuple[str, float, float, float], ...] = field(init=False, repr=False, compare=False)
    _starts: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        centre = np.asarray(self.centre_mm, dtype=np.float64)
        if centre.ndim == 0:
            centre = np.full(N_AXES, float(centre))
        if centre.shape != (N_AXES,) or not np.all(np.isfinite(centre)):
            raise ParameterError(f"excitation.centre_mm: {centre.tolist()} must be {N_AXES} finite values")
        centre.setflags(write=False)
        object.__setattr__(self, "centre_mm", centre)
        for name in ("speed_mm_s", "cruise_s", "reversal_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ParameterError(f"excitation.{name}: {value} must be finite and > 0")
        if self.n_strokes < 1:
            raise ParameterError(f"excitation.n_strokes: {self.n_strokes} must be >= 1")
        if len(self.ripple_cycles) != len(self.ripple_depth):
            raise ParameterError(
                f"excitation.ripple_depth: {len(self.ripple_depth)} values for {len(self.ripple_cycles)} ripple_cycles"
            )
        if any(k < 1 for k in self.ripple_cycles):
            raise ParameterError(f"excitation.ripple_cycles: {self.ripple_cycles} must all be >= 1")
        depth = sum(self.ripple_depth)
        # Below 2ΣA = 1 the cruise never slows to a stop, so it never sticks.
        if any(a < 0 for a in self.ripple_depth) or not 2 * depth < 1:
            raise ParameterError(f"excitation.ripple_depth: {self.ripple_depth} must be >= 0 with sum < 0.5")
        object.__setattr__(self, "_segments", self._layout())
        object.__setattr__(self, "_starts", tuple(segment[1] for segment in self._segments))

    def _layout(self) -> tuple[tuple[str, float, float, float], ...]:
        """(kind, start time [s], direction, unit position at start [mm per mm/s]) per segment."""
        segments: list[tuple[str, float, float, float]] = []
        t, p = 0.0, 0.0
        segments.append(("ramp_up", t, 1.0, p))
        t, p = t + self.reversal_s, p + self.reversal_s / 2
        stroke = self.cruise_s * (1.0 - sum(self.ripple_depth))
        for i in range(self.n_strokes):
            direction = 1.0 if i % 2 == 0 else -1.0
            if i > 0:
                # A reversal returns to where it began: it ends at the previous cruise's end.
                segments.append(("reversal", t, direction, p))
                t += self.reversal_s
            segments.append(("cruise", t, direction, p))
            t, p = t + self.cruise_s, p + direction * stroke
        last = 1.0 if self.n_strokes % 2 == 1 else -1.0
        segments.append(("ramp_down", t, last, p))
        segments.append(("rest", t + self.reversal_s, 0.0, p + last * self.reversal_s / 2))
        return tuple(segments)

    @property
    def duration_s(self) -> float:
        """Time from the start to rest again [s]."""
        return self._segments[-1][1]

    @property
    def start_mm(self) -> FloatArray:
        """Where the excitation starts and (for even ``n_strokes``) ends, at rest [mm], (3,)."""
        out: FloatArray = self.centre_mm + self.speed_mm_s * self._unit_extent()[0]
        return out

    def _unit_extent(self) -> tuple[float, float]:
        """Lowest and highest unit position relative to the cruises' centre [mm per mm/s]."""
        stroke = self.cruise_s * (1.0 - sum(self.ripple_depth))
        # The start ramp reaches V·T/2 below the cruises, a reversal V·T/π beyond them (so the
        # bottom reversals stay above the start); an odd stroke count ends with a ramp up top.
        top = self.reversal_s / 2 if self.n_strokes % 2 == 1 else self.reversal_s / math.pi
        return -(stroke + self.reversal_s) / 2, stroke / 2 + top

    def extent_mm(self) -> tuple[FloatArray, FloatArray]:
        """The lowest and highest reference position [mm], each (3,)."""
        low, high = self._unit_extent()
        return self.centre_mm + self.speed_mm_s * low, self.centre_mm + self.speed_mm_s * high

    def unit_profile(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The shape per unit speed: position [mm], velocity [mm/s], acceleration [mm/s²] per mm/s.

        ``t_s`` (k,); each result (k,).  Position is relative to :attr:`start_mm`.  Before 0 and
        after :attr:`duration_s` the profile is at rest.
        """
        t = np.asarray(t_s, dtype=np.float64)
        p = np.zeros_like(t)
        dp = np.zeros_like(t)
        ddp = np.zeros_like(t)
        T = self.reversal_s
        w = math.pi / T
        ends = [s[1] for s in self._segments[1:]] + [math.inf]
        for (kind, t0, direction, p0), t1 in zip(self._segments, ends, strict=True):
            inside = (t >= t0) & (t < t1)
            if not np.any(inside):
                continue
            tau = t[inside] - t0
            if kind == "ramp_up":
                pos = 0.5 * (tau - np.sin(w * tau) / w)
                vel = 0.5 * (1.0 - np.cos(w * tau))
                acc = 0.5 * w * np.sin(w * tau)
            elif kind == "ramp_down":
                pos = direction * 0.5 * (tau + np.sin(w * tau) / w)
                vel = direction * 0.5 * (1.0 + np.cos(w * tau))
                acc = -direction * 0.5 * w * np.sin(w * tau)
            elif kind == "reversal":
                pos = -direction * np.sin(w * tau) / w
                vel = -direction * np.cos(w * tau)
                acc = direction * w * np.sin(w * tau)
            elif kind == "cruise":
                pos, vel, acc = tau.copy(), np.ones_like(tau), np.zeros_like(tau)
                for k, depth in zip(self.ripple_cycles, self.ripple_depth, strict=True):
                    wk = 2.0 * math.pi * k / self.cruise_s
                    pos -= depth * (tau - np.sin(wk * tau) / wk)
                    vel -= depth * (1.0 - np.cos(wk * tau))
                    acc -= depth * wk * np.sin(wk * tau)
                pos, vel, acc = direction * pos, direction * vel, direction * acc
            else:  # rest
                pos, vel, acc = np.zeros_like(tau), np.zeros_like(tau), np.zeros_like(tau)
            p[inside] = p0 + pos
            dp[inside] = vel
            ddp[inside] = acc
        return p, dp, ddp

    def sample(self, t_s: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Desired position [mm], velocity [mm/s], acceleration [mm/s²] at ``t_s``, as ``Move.sample``.

        Scalar ``t_s``: each result (3,); ``t_s`` of shape (k,): (k, 3).  Every axis follows the
        same shape about its own centre.
        """
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        p, dp, ddp = self.unit_profile(t)
        v = self.speed_mm_s
        x = self.start_mm + v * p[:, None]
        vel = np.broadcast_to(v * dp[:, None], x.shape).copy()
        acc = np.broadcast_to(v * ddp[:, None], x.shape).copy()
        if np.ndim(t_s) == 0:
            return x[0], vel[0], acc[0]
        return x, vel, acc

    def unit_one(self, t_s: float) -> tuple[float, float, float]:
        """:meth:`unit_profile` at one instant, in scalar arithmetic.

        The live loop samples the reference once per period; the array path costs tens of
        microseconds per call in temporaries, this a few.
        """
        segments = self._segments
        k = bisect.bisect_right(self._starts, t_s) - 1
        if k < 0:
            return 0.0, 0.0, 0.0
        kind, t0, direction, p0 = segments[k]
        tau = t_s - t0
        w = math.pi / self.reversal_s
        if kind == "ramp_up":
            return (
                p0 + 0.5 * (tau - math.sin(w * tau) / w),
                0.5 * (1.0 - math.cos(w * tau)),
                0.5 * w * math.sin(w * tau),
            )
        if kind == "ramp_down":
            return (
                p0 + direction * 0.5 * (tau + math.sin(w * tau) / w),
                direction * 0.5 * (1.0 + math.cos(w * tau)),
                -direction * 0.5 * w * math.sin(w * tau),
            )
        if kind == "reversal":
            return (
                p0 - direction * math.sin(w * tau) / w,
                -direction * math.cos(w * tau),
                direction * w * math.sin(w * tau),
            )
        if kind == "cruise":
            pos, vel, acc = tau, 1.0, 0.0
            for cycles, depth in zip(self.ripple_cycles, self.ripple_depth, strict=True):
                wk = 2.0 * math.pi * cycles / self.cruise_s
                pos -= depth * (tau - math.sin(wk * tau) / wk)
                vel -= depth * (1.0 - math.cos(wk * tau))
                acc -= depth * wk * math.sin(wk * tau)
            return p0 + direction * pos, direction * vel, direction * acc
        return p0, 0.0, 0.0  # rest

    def peaks(self) -> tuple[float, float]:
        """Peak |velocity| [mm/s] and |acceleration| [mm/s²] of the reference (every axis alike)."""
        t = np.arange(0.0, self.duration_s, 1e-4)
        _, dp, ddp = self.unit_profile(t)
        return self.speed_mm_s * float(np.max(np.abs(dp))), self.speed_mm_s * float(np.max(np.abs(ddp)))

    def reference(self, sample_period_s: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The reference precomputed per period: time [s] (k,), then position, velocity, acceleration (k, 3).

        k covers :attr:`duration_s` and one more period at rest.
        """
        if not (math.isfinite(sample_period_s) and 0 < sample_period_s <= 1.0):
            raise ParameterError(f"sample_period_s: {sample_period_s} must be in (0, 1]")
        n = math.ceil(self.duration_s / sample_period_s) + 1
        t: FloatArray = np.arange(n, dtype=np.float64) * sample_period_s
        x, v, a = self.sample(t)
        return t, x, v, a


@dataclass(frozen=True)
class ExcitationMove:
    """An :class:`Excitation` placed in loop time: it starts at ``t0_s`` [s].

    It answers what the live loop asks of a planned move (``sample``, ``start_mm``,
    ``target_mm``, ``duration_s``, ``end_s``, ``peaks``, ``extent_mm``).  ``peak_velocity_mm_s``
    and ``peak_acceleration_mm_s2`` are :meth:`Excitation.peaks`, computed once by whoever
    builds the move, so that the loop never samples the whole profile.
    """

    excitation: Excitation
    t0_s: float
    peak_velocity_mm_s: float
    peak_acceleration_mm_s2: float

    @property
    def start_mm(self) -> FloatArray:
        return self.excitation.start_mm

    @property
    def target_mm(self) -> FloatArray:
        """Where it comes to rest: the position at the end [mm], (3,)."""
        end, _, _ = self.excitation.sample(self.excitation.duration_s + 1.0)
        return end

    @property
    def duration_s(self) -> float:
        return self.excitation.duration_s

    @property
    def end_s(self) -> float:
        return self.t0_s + self.excitation.duration_s

    def retimed(self, t0_s: float) -> ExcitationMove:
        """The same excitation starting at ``t0_s`` [s]."""
        return dataclasses.replace(self, t0_s=t0_s)

    def sample(self, t_s: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """As ``Move.sample``: scalar ``t_s`` gives (3,) each, an array (k,) gives (k, 3)."""
        if np.ndim(t_s) == 0:
            exc = self.excitation
            p, dp, ddp = exc.unit_one(float(t_s) - self.t0_s)
            v = exc.speed_mm_s
            ones = np.ones(N_AXES)
            return exc.start_mm + v * p, ones * (v * dp), ones * (v * ddp)
        return self.excitation.sample(np.asarray(t_s, dtype=np.float64) - self.t0_s)

    def peaks(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per-axis peak |velocity| [mm/s], |acceleration| [mm/s²] and |jerk| (not bounded here: inf)."""
        ones = np.ones(N_AXES)
        return ones * self.peak_velocity_mm_s, ones * self.peak_acceleration_mm_s2, ones * math.inf

    def extent_mm(self) -> tuple[FloatArray, FloatArray]:
        """The lowest and highest reference position per axis [mm], each (3,)."""
        return self.excitation.extent_mm()


def _per_axis(name: str, value: object, *, positive: bool = False, infinite: bool = False) -> FloatArray:
    """A per-axis vector (3,) from a scalar or three values; ``infinite`` admits +inf (no limit)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(N_AXES, float(arr))
    if arr.shape != (N_AXES,):
        raise ParameterError(f"{name}: expected {N_AXES} values (one per axis), got shape {arr.shape}")
    for axis, x in enumerate(arr):
        finite = math.isfinite(x) or (infinite and x == math.inf)
        if not finite or (positive and not x > 0):
            raise ParameterError(f"{name}[{axis}]: {x} must be finite{' and > 0' if positive else ''}")
    return arr


def design_excitation(
    soft_min_mm: object,
    soft_max_mm: object,
    *,
    command_limit_v: float,
    theta1_max_v_s2_mm: object,
    theta2_max_v_s_mm: object,
    friction_max_v: object,
    command_fraction: float = 0.7,
    max_velocity_mm_s: object = math.inf,
    max_acceleration_mm_s2: object = math.inf,
    margin_mm: float = 2.0,
    n_strokes: int = 4,
    reversal_s: float = 0.25,
    ripple_hz: tuple[float, ...] = (2.5, 5.5, 9.0),
    ripple_depth: tuple[float, ...] = (0.12, 0.08, 0.05),
    min_speed_mm_s: float = 8.0,
) -> Excitation:
    """The fastest excitation that stays inside the soft limits and below the command budget.

    ``soft_min_mm``, ``soft_max_mm`` (3,) [mm]: every axis's reference stays ``margin_mm`` inside
    them; the axes share one reference, centred in the intersection of their ranges.  The
    feed-forward of the worst plant in the controller's box, θ1max |ẍ| + θ2max |ẋ| + fmax
    (``theta*_max``, ``friction_max_v``, per axis), must stay below ``command_fraction`` of
    ``command_limit_v`` [V]: the rest is headroom for feedback.  Optional per-axis
    ``max_velocity_mm_s``/``max_acceleration_mm_s2`` are the machine's move limits.  The ripple
    is placed near ``ripple_hz`` [Hz] (rounded to whole cycles per cruise).  The slowest cruise
    speed must be at least 1.5 × ``min_speed_mm_s``, the fit's exclusion threshold, or this
    raises :class:`ParameterError` naming the bound that forced the speed down.
    """
    lo = _per_axis("soft_min_mm", soft_min_mm)
    hi = _per_axis("soft_max_mm", soft_max_mm)
    th1 = _per_axis("theta1_max_v_s2_mm", theta1_max_v_s2_mm, positive=True)
    th2 = _per_axis("theta2_max_v_s_mm", theta2_max_v_s_mm, positive=True)
    fmax = _per_axis("friction_max_v", friction_max_v)
    vmax = _per_axis("max_velocity_mm_s", max_velocity_mm_s, positive=True, infinite=True)
    amax = _per_axis("max_acceleration_mm_s2", max_acceleration_mm_s2, positive=True, infinite=True)
    if not (math.isfinite(command_limit_v) and command_limit_v > 0):
        raise ParameterError(f"command_limit_v: {command_limit_v} must be finite and > 0")
    if not 0 < command_fraction <= 1:
        raise ParameterError(f"command_fraction: {command_fraction} must be in (0, 1]")
    if not (math.isfinite(margin_mm) and margin_mm >= 0):
        raise ParameterError(f"margin_mm: {margin_mm} must be finite and >= 0")
    if len(ripple_hz) != len(ripple_depth) or any(not (math.isfinite(f) and f > 0) for f in ripple_hz):
        raise ParameterError(f"ripple_hz: {ripple_hz} must be positive, one per ripple_depth {ripple_depth}")
    low = float(np.max(lo)) + margin_mm
    high = float(np.min(hi)) - margin_mm
    if not high > low:
        raise ParameterError(
            f"soft limits: the axes' common range [{np.max(lo):g}, {np.min(hi):g}] mm less a {margin_mm:g} mm "
            "margin leaves no room to move"
        )
    budget_v = command_fraction * command_limit_v - fmax
    for axis in range(N_AXES):
        if budget_v[axis] <= 0:
            raise ParameterError(
                f"friction_max_v[{axis}]: {fmax[axis]:g} V leaves no command for motion under "
                f"{command_fraction:g} × {command_limit_v:g} V"
            )

    def fastest(exc: Excitation) -> tuple[float, str]:
        """The highest speed this shape allows, and the bound that sets it."""
        t = np.arange(0.0, exc.duration_s, 1e-4)
        _, dp, ddp = exc.unit_profile(t)
        v_peak, a_peak = float(np.max(np.abs(dp))), float(np.max(np.abs(ddp)))
        candidates = [(math.inf, "none")]
        for axis in range(N_AXES):
            # Feed-forward per unit speed, at its worst instant along the path.
            per_unit_v = float(np.max(th1[axis] * np.abs(ddp) + th2[axis] * np.abs(dp)))
            candidates.append((budget_v[axis] / per_unit_v, f"the command budget of axis {axis}"))
            candidates.append((vmax[axis] / v_peak, f"max_velocity_mm_s[{axis}] {vmax[axis]:g}"))
            candidates.append((amax[axis] / a_peak, f"max_acceleration_mm_s2[{axis}] {amax[axis]:g}"))
        return min(candidates)

    def shaped(speed: float, cruise_s: float) -> Excitation:
        cycles = tuple(max(1, round(f * cruise_s)) for f in ripple_hz)
        return Excitation(np.zeros(N_AXES), speed, cruise_s, reversal_s, n_strokes, cycles, ripple_depth)

    # The shape depends on the speed only through the cruise time that fills the range, so guess
    # the speed on a nominal one-second cruise, fit the cruise to the range, then take the exact
    # speed for that shape; a lower speed only shortens the path, which stays inside.
    room = high - low
    speed, bound = fastest(shaped(1.0, 1.0))
    keep = 1.0 - sum(ripple_depth)
    # Unit extent = cruise·keep + the ends (ramps, reversals), which do not depend on the cruise.
    unit_low, unit_high = shaped(1.0, 1.0)._unit_extent()
    ends = unit_high - unit_low - keep
    cruise_s = (room / speed - ends) / keep
    shortest_s = 1.0 / min(ripple_hz)
    if cruise_s < shortest_s:
        # Too short a cruise for its slowest ripple: slow down so the range holds one such cycle.
        cruise_s = shortest_s
        speed = room / (cruise_s * keep + ends)
        bound = f"the soft range ({room:g} mm inside the margins)"
    exact, exact_bound = fastest(shaped(1.0, cruise_s))
    if exact < speed:
        speed, bound = exact, exact_bound
    slowest = speed * (1.0 - 2.0 * sum(ripple_depth))
    # A margin over the threshold so that tracking error does not drop cruise samples.
    if slowest < 1.5 * min_speed_mm_s:
        raise ParameterError(
            f"excitation: {bound} allows only {speed:.3g} mm/s, whose slowest cruise {slowest:.3g} mm/s is "
            f"below 1.5 × min_speed_mm_s {min_speed_mm_s:g}"
        )
    shape = shaped(speed, cruise_s)
    ext_lo, ext_hi = shape.extent_mm()
    # Centre the path's extent (not its cruises) in the free range.
    centre = (low + high) / 2 - (float(ext_lo[0]) + float(ext_hi[0])) / 2
    return Excitation(
        np.full(N_AXES, centre), speed, cruise_s, reversal_s, n_strokes, shape.ripple_cycles, ripple_depth
    )


# --- the fit ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisFit:
    """One axis's estimates, with their covariance and how well the model explains the trace.

    ``covariance`` (4, 4) is over (θ1, θ2, f₊, f₋) in the units of :data:`PARAMETERS`; ``nrmse``
    is the RMS residual of the filtered command over its standard deviation (0: perfect);
    ``samples_used`` counts the kept windows, ``samples_positive``/``samples_negative`` by
    direction.
    """

    axis: int
    theta1_v_s2_mm: float
    theta2_v_s_mm: float
    coulomb_positive_v: float
    coulomb_negative_v: float
    covariance: FloatArray
    nrmse: float
    samples_used: int
    samples_positive: int
    samples_negative: int

    @property
    def estimates(self) -> FloatArray:
        """(θ1, θ2, f₊, f₋), shape (4,)."""
        return np.array([self.theta1_v_s2_mm, self.theta2_v_s_mm, self.coulomb_positive_v, self.coulomb_negative_v])

    @property
    def standard_errors(self) -> FloatArray:
        """Standard errors of :attr:`estimates`, shape (4,)."""
        out: FloatArray = np.sqrt(np.maximum(np.diag(self.covariance), 0.0))
        return out

    def confidence_interval(self, level_z: float = Z95) -> tuple[FloatArray, FloatArray]:
        """(low, high), each (4,): estimate ∓ ``level_z`` standard errors (default 95 %)."""
        se = self.standard_errors
        return self.estimates - level_z * se, self.estimates + level_z * se

    @property
    def k0_mm_v_s(self) -> float:
        """The paper's K0 = 1/θ2 [mm/(V·s)]."""
        return paper_constants(self.theta1_v_s2_mm, self.theta2_v_s_mm)[0]

    @property
    def tau_s(self) -> float:
        """The paper's τ = θ1/θ2 [s]."""
        return paper_constants(self.theta1_v_s2_mm, self.theta2_v_s_mm)[1]

    def paper_standard_errors(self) -> tuple[float, float]:
        """Standard errors of (K0, τ) to first order (the delta method on θ1, θ2's covariance)."""
        t1, t2 = self.theta1_v_s2_mm, self.theta2_v_s_mm
        cov = self.covariance[:2, :2]
        grad_k0 = np.array([0.0, -1.0 / t2**2])
        grad_tau = np.array([1.0 / t2, -t1 / t2**2])
        return (
            math.sqrt(max(float(grad_k0 @ cov @ grad_k0), 0.0)),
            math.sqrt(max(float(grad_tau @ cov @ grad_tau), 0.0)),
        )


@dataclass(frozen=True)
class ParameterBox:
    """A proposed box for the adaptive controllers, in their layout: axis × (θ1, θ2, d), (3, 3) each."""

    theta_min: FloatArray
    theta0: FloatArray
    theta_max: FloatArray


@dataclass(frozen=True)
class IdentificationResult:
    """The fit of every axis and the settings it was made with."""

    axes: tuple[AxisFit, ...]
    sample_period_s: float
    duration_s: float
    filter_half_width_s: float
    min_speed_mm_s: float
    command_limit_v: float

    def proposed_box(self, sigmas: float = 3.0, margin: float = 0.2) -> ParameterBox:
        """Each estimate widened by ``sigmas`` standard errors plus ``margin`` × |estimate|.

        θ1 and θ2 keep at least a tenth of their estimate as the lower bound (both must be > 0,
        the controllers refuse θ1min <= 0).  d's box spans [-f₋, f₊] widened the same way and
        always contains 0; it does not cover breakaway friction, which the fit excludes.
        """
        if not (math.isfinite(sigmas) and sigmas >= 0 and math.isfinite(margin) and margin >= 0):
            raise ParameterError(f"sigmas, margin: {sigmas}, {margin} must be finite and >= 0")
        lo = np.zeros((N_AXES, 3))
        hi = np.zeros((N_AXES, 3))
        x0 = np.zeros((N_AXES, 3))
        for fit in self.axes:
            est, se = fit.estimates, fit.standard_errors
            widen = sigmas * se + margin * np.abs(est)
            for j in (0, 1):
                lo[fit.axis, j] = max(est[j] - widen[j], 0.1 * est[j])
                hi[fit.axis, j] = est[j] + widen[j]
                x0[fit.axis, j] = est[j]
            lo[fit.axis, 2] = min(0.0, -(est[3] + widen[3]))
            hi[fit.axis, 2] = max(0.0, est[2] + widen[2])
        return ParameterBox(lo, x0, hi)

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures: settings, then per axis estimates, errors, intervals, K0, τ, box."""
        box = self.proposed_box()
        axes = []
        for fit in self.axes:
            low, high = fit.confidence_interval()
            se = fit.standard_errors
            k0_se, tau_se = fit.paper_standard_errors()
            entry: dict[str, Any] = {"axis": fit.axis}
            for j, name in enumerate(PARAMETERS):
                entry[name] = float(fit.estimates[j])
                entry[f"{name}_se"] = float(se[j])
                entry[f"{name}_ci95"] = [float(low[j]), float(high[j])]
            entry.update(
                {
                    "k0_mm_v_s": fit.k0_mm_v_s,
                    "k0_mm_v_s_se": k0_se,
                    "tau_s": fit.tau_s,
                    "tau_s_se": tau_se,
                    "nrmse": fit.nrmse,
                    "samples_used": fit.samples_used,
                    "samples_positive": fit.samples_positive,
                    "samples_negative": fit.samples_negative,
                    "box_min": box.theta_min[fit.axis].tolist(),
                    "box_max": box.theta_max[fit.axis].tolist(),
                }
            )
            axes.append(entry)
        return {
            "sample_period_s": self.sample_period_s,
            "duration_s": self.duration_s,
            "filter_half_width_s": self.filter_half_width_s,
            "min_speed_mm_s": self.min_speed_mm_s,
            "command_limit_v": self.command_limit_v,
            "box_columns": ["theta1_v_s2_mm", "theta2_v_s_mm", "d_v"],
            "axes": axes,
        }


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
