"""The excitation: a smooth back-and-forth position reference that identifies every axis (see the package docstring)."""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from arcsync_core.errors import ParameterError
from arcsync_core.identification.model import N_AXES, FloatArray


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

    def sample_into(self, out: FloatArray, t_s: float) -> None:
        """:meth:`sample` at one instant ``t_s`` [s] into ``out`` (3, 3): rows position [mm],
        velocity [mm/s], acceleration [mm/s²] (as ``Move.sample_into``, for the live loop)."""
        exc = self.excitation
        p, dp, ddp = exc.unit_one(t_s - self.t0_s)
        v = exc.speed_mm_s
        out[0] = exc.start_mm + v * p
        out[1] = v * dp
        out[2] = v * ddp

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
