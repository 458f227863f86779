"""Point-to-point moves for three axes that start and finish together, and sequences of them.

A move maps time to a normalised progress s(τ) ∈ [0, 1], τ = (t - t0)/T, shared by all axes:
x_d(t) = start + (target - start) · s(τ).  Because every axis uses the same s, all axes start,
accelerate and arrive together, which is what synchronised motion asks of its reference.

Profiles:
- ``cycloidal``: the paper's move, s = τ - sin(2πτ)/(2π) (zero velocity and acceleration at
  both ends).
- ``trapezoidal``: constant acceleration, cruise, constant deceleration.
- ``scurve``: jerk-limited (seven segments), acceleration ramps in and out.

A move is given a duration, or velocity/acceleration (and jerk) limits per axis from which the
shortest duration that keeps every axis within its limits is found.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from arcsync_core.kernel.period_kernel import scale_path, stop_ramp_sample

FloatArray = NDArray[np.float64]
Profile = Literal["cycloidal", "trapezoidal", "scurve"]
MIN_DURATION_S = 1e-4
"""Shortest move the planner makes [s]: below it a move's peaks (∝ 1/T², 1/T³) leave the range
where they mean anything (T² underflows to 0 near 1e-162).  The live machine asks for several
periods on top of this."""
MAX_DURATION_S = 1e6
"""Longest move the planner makes [s] (11.6 days); the machine's own ceiling is far lower."""
PROFILES: tuple[Profile, ...] = ("cycloidal", "trapezoidal", "scurve")


@dataclass(frozen=True)
class Shape:
    """The normalised progress s(τ) on τ ∈ [0, 1] as a piecewise-linear s''(τ).

    ``breaks`` are the segment boundaries (ascending, from 0 to 1); ``acc_start`` and
    ``acc_end`` the normalised acceleration at each segment's ends.  The cycloid is handled in
    closed form instead (``kind == "cycloidal"``).
    """

    kind: Profile
    breaks: tuple[float, ...] = ()
    acc_start: tuple[float, ...] = ()
    acc_end: tuple[float, ...] = ()

    def evaluate_one(self, tau: float) -> tuple[float, float, float]:
        """:meth:`evaluate` at one τ, as floats (the cycloid in closed form with ``math``)."""
        if self.kind == "cycloidal":
            tau = min(1.0, max(0.0, tau))
            w = 2.0 * math.pi
            sin_wt = math.sin(w * tau)
            return tau - sin_wt / w, 1.0 - math.cos(w * tau), w * sin_wt
        s, ds, dds = self.evaluate(np.array([tau]))
        return float(s[0]), float(ds[0]), float(dds[0])

    def evaluate(self, tau: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(s, ds/dτ, d²s/dτ²) at τ (clipped to [0, 1]), each shaped like ``tau``."""
        tau = np.clip(tau, 0.0, 1.0)
        if self.kind == "cycloidal":
            w = 2.0 * np.pi
            s = tau - np.sin(w * tau) / w
            ds = 1.0 - np.cos(w * tau)
            dds = w * np.sin(w * tau)
            return s, ds, dds
        s = np.zeros_like(tau)
        ds = np.zeros_like(tau)
        dds = np.zeros_like(tau)
        s0 = v0 = 0.0
        for k in range(len(self.acc_start)):
            t0, t1 = self.breaks[k], self.breaks[k + 1]
            a0, a1 = self.acc_start[k], self.acc_end[k]
            length = t1 - t0
            slope = (a1 - a0) / length if length > 0 else 0.0
            last = k == len(self.acc_start) - 1
            inside = (tau >= t0) & ((tau <= t1) if last else (tau < t1))
            d = tau[inside] - t0
            dds[inside] = a0 + slope * d
            ds[inside] = v0 + a0 * d + slope * d * d / 2.0
            s[inside] = s0 + v0 * d + a0 * d * d / 2.0 + slope * d**3 / 6.0
            s0 = s0 + v0 * length + a0 * length**2 / 2.0 + slope * length**3 / 6.0
            v0 = v0 + a0 * length + slope * length**2 / 2.0
        return s, ds, dds

    def peaks(self) -> tuple[float, float, float]:
        """max |s'|, max |s''| and max |s'''| over τ ∈ [0, 1] (s''' infinite at a jump)."""
        if self.kind == "cycloidal":
            return 2.0, 2.0 * np.pi, 4.0 * np.pi**2
        tau = np.linspace(0.0, 1.0, 4001)
        _, ds, dds = self.evaluate(tau)
        jerks = [
            abs(self.acc_end[k] - self.acc_start[k]) / (self.breaks[k + 1] - self.breaks[k])
            for k in range(len(self.acc_start))
            if self.breaks[k + 1] > self.breaks[k]
        ]
        # A jump in acceleration between segments is an infinite jerk.
        for k in range(len(self.acc_start) - 1):
            if abs(self.acc_end[k] - self.acc_start[k + 1]) > 1e-12:
                jerks.append(np.inf)
        return float(np.max(np.abs(ds))), float(np.max(np.abs(dds))), float(max(jerks, default=0.0))


def _symmetric_shape(kind: Profile, accel_fraction: float, jerk_fraction: float) -> Shape:
    """An accelerate-cruise-decelerate shape normalised so that s(1) = 1.

    ``accel_fraction`` is the share of the move spent accelerating (≤ 0.5), ``jerk_fraction``
    the share of the acceleration phase spent ramping the acceleration in and out (≤ 0.5
    each side; 0 for trapezoidal).
    """
    fa = accel_fraction
    fj = jerk_fraction * fa
    breaks = [0.0, fj, fa - fj, fa, 1.0 - fa, 1.0 - fa + fj, 1.0 - fj, 1.0]
    if fj > 0:
        # Jerk in, hold, jerk out; cruise; the mirror image to stop.
        acc_start = [0.0, 1.0, 1.0, 0.0, 0.0, -1.0, -1.0]
        acc_end = [1.0, 1.0, 0.0, 0.0, -1.0, -1.0, 0.0]
    else:
        # Trapezoidal velocity: the jerk segments have zero length.
        acc_start = [1.0, 1.0, 1.0, 0.0, -1.0, -1.0, -1.0]
        acc_end = list(acc_start)
    shape = Shape(kind, tuple(breaks), tuple(acc_start), tuple(acc_end))
    s_end, _, _ = shape.evaluate(np.array([1.0]))
    scale = 1.0 / float(s_end[0])
    return Shape(kind, tuple(breaks), tuple(x * scale for x in acc_start), tuple(x * scale for x in acc_end))


def _time_optimal(distance: float, v_max: float, a_max: float, j_max: float) -> tuple[float, float, float]:
    """Shortest (T, accel_fraction, jerk_fraction) for one axis of the symmetric profile."""

    def accel_time(v: float) -> tuple[float, float]:
        if np.isinf(j_max):
            return v / a_max, 0.0
        if v * j_max < a_max**2:
            tj = np.sqrt(v / j_max)
            return 2.0 * tj, tj
        tj = a_max / j_max
        return v / a_max + tj, tj

    ta, tj = accel_time(v_max)
    if distance >= v_max * ta:
        total = distance / v_max + ta
    else:
        # The axis never reaches v_max: bisect on the peak velocity reached.
        lo, hi = 0.0, v_max
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if mid * accel_time(mid)[0] < distance:
                lo = mid
            else:
                hi = mid
        ta, tj = accel_time(hi)
        total = 2.0 * ta
    if not total > 0.0:
        return 0.0, 0.5, 0.0
    return total, min(ta / total, 0.5), (tj / ta if ta > 0 else 0.0)


LIMIT_RANGE = (1e-6, 1e12)
"""Range a velocity [mm/s], acceleration [mm/s²] or jerk [mm/s³] limit may take: outside it the
time-optimal arithmetic over- or underflows, and no machine has such limits."""
MAX_POSITION_MM = 1e6
"""Largest |position| [mm] the planner takes (a kilometre): far beyond any axis, far inside float range."""
MIN_DISTANCE_MM = 1e-9
"""An axis moving less than this [mm] is taken as not moving when a duration is found from limits."""


def _finite_positive_vector(name: str, value: object) -> FloatArray:
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,)).copy()
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: {value!r} must be one number or one per axis") from None
    lo, hi = LIMIT_RANGE
    if not (np.all(arr >= lo) and np.all(arr <= hi)):
        raise ParameterError(f"{name}: {arr.tolist()} must be in [{lo:g}, {hi:g}] on every axis")
    return arr


def _is_instant(t_s: FloatArray | float) -> bool:
    """Whether ``t_s`` is one instant (a scalar): a float is asked first, since ``np.ndim`` of a
    float costs the live loop's one sample per period most of a microsecond."""
    return isinstance(t_s, float) or np.ndim(t_s) == 0


@dataclass(frozen=True)
class Move:
    """One synchronised point-to-point move of all three axes, starting at ``t0_s``."""

    start_mm: FloatArray
    target_mm: FloatArray
    duration_s: float
    shape: Shape
    t0_s: float = 0.0

    @property
    def end_s(self) -> float:
        return self.t0_s + self.duration_s

    def retimed(self, t0_s: float) -> Move:
        """The same move starting at ``t0_s`` [s]: a plan depends on its start time only through
        ``t0_s``, so this is exactly the move :func:`plan_move` gives with that ``t0_s``."""
        return dataclasses.replace(self, t0_s=t0_s)

    def sample(self, t_s: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Desired position [mm], velocity [mm/s], acceleration [mm/s²] at ``t_s``.

        For scalar ``t_s`` each result has shape ``(3,)``; for ``t_s`` of shape ``(k,)``,
        ``(k, 3)``.  Before the start the move holds its start; after the end, its target.
        """
        if _is_instant(t_s):
            out = np.empty((3, 3))
            self.sample_into(out, float(t_s))
            return out[0], out[1], out[2]
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        tau = (t - self.t0_s) / self.duration_s
        s, ds, dds = self.shape.evaluate(tau)
        distance = self.target_mm - self.start_mm
        x = self.start_mm + distance * s[:, None]
        v = distance * (ds / self.duration_s)[:, None]
        a = distance * (dds / self.duration_s**2)[:, None]
        if np.ndim(t_s) == 0:
            return x[0], v[0], a[0]
        return x, v, a

    def sample_into(self, out: FloatArray, t_s: float) -> None:
        """:meth:`sample` at one instant ``t_s`` [s] into ``out`` (3, 3): rows position [mm],
        velocity [mm/s], acceleration [mm/s²] (the live loop passes a buffer of its own, so that
        a period allocates no arrays for its reference)."""
        # The progress in scalar arithmetic, scaled onto the axes in one compiled call (the same
        # operations as the array path's; as numpy calls on 3-element arrays they were most of
        # the sample's cost).
        s0, ds0, dds0 = self.shape.evaluate_one((t_s - self.t0_s) / self.duration_s)
        scale_path(out, self.start_mm, self.target_mm, s0, ds0 / self.duration_s, dds0 / self.duration_s**2)

    def extent_mm(self) -> tuple[FloatArray, FloatArray]:
        """The lowest and highest position per axis [mm], each (3,): every profile is monotone
        per axis, so the path lies between its two ends."""
        return np.minimum(self.start_mm, self.target_mm), np.maximum(self.start_mm, self.target_mm)

    def peaks(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per-axis peak |velocity| [mm/s], |acceleration| [mm/s²] and |jerk| [mm/s³]."""
        sv, sa, sj = self.shape.peaks()
        d = np.abs(self.target_mm - self.start_mm)
        # An axis that does not move has no jerk, even where the shape's is infinite.
        jerk = np.where(d > 0, d * sj if np.isfinite(sj) else np.inf, 0.0) / self.duration_s**3
        return d * sv / self.duration_s, d * sa / self.duration_s**2, jerk


def plan_move(
    start_mm: object,
    target_mm: object,
    profile: Profile = "cycloidal",
    *,
    duration_s: float | None = None,
    max_velocity_mm_s: object = None,
    max_acceleration_mm_s2: object = None,
    max_jerk_mm_s3: object = None,
    t0_s: float = 0.0,
    accel_fraction: float = 0.25,
    jerk_fraction: float = 0.5,
) -> Move:
    """Plan a move from ``start_mm`` to ``target_mm`` (shape ``(3,)`` each).

    Give ``duration_s``, or limits (per axis or one for all): ``max_velocity_mm_s`` and
    ``max_acceleration_mm_s2``, plus ``max_jerk_mm_s3`` for ``scurve``.  With limits the
    duration is the shortest that keeps every axis within them.  With a duration the
    trapezoidal and S-curve shapes use ``accel_fraction`` and ``jerk_fraction``.
    """
    start = np.asarray(start_mm, dtype=np.float64).reshape(-1)
    target = np.asarray(target_mm, dtype=np.float64).reshape(-1)
    for name, arr in (("start_mm", start), ("targets_mm", target)):
        if arr.shape != (3,):
            raise ParameterError(f"{name}: expected 3 values (one per axis), got {arr.size}")
        if not np.all(np.abs(arr) <= MAX_POSITION_MM):
            raise ParameterError(f"{name}: {arr.tolist()} must be finite and within ±{MAX_POSITION_MM:g} mm")
    if profile not in PROFILES:
        raise ParameterError(f"profile: {profile!r} must be one of {', '.join(PROFILES)}")
    if not np.isfinite(t0_s):
        raise ParameterError(f"t0_s: {t0_s} must be finite")
    if not 0.0 < accel_fraction <= 0.5:
        raise ParameterError(f"accel_fraction: {accel_fraction} must be in (0, 0.5]")
    if not 0.0 <= jerk_fraction <= 0.5:
        raise ParameterError(f"jerk_fraction: {jerk_fraction} must be in [0, 0.5]")
    distance = np.abs(target - start)

    if duration_s is not None:
        if not (MIN_DURATION_S <= duration_s <= MAX_DURATION_S):
            raise ParameterError(f"duration_s: {duration_s} s must be in [{MIN_DURATION_S:g}, {MAX_DURATION_S:g}] s")
        if profile == "cycloidal":
            shape = Shape("cycloidal")
        else:
            shape = _symmetric_shape(profile, accel_fraction, jerk_fraction if profile == "scurve" else 0.0)
        return Move(start, target, float(duration_s), shape, t0_s)

    if max_velocity_mm_s is None or max_acceleration_mm_s2 is None:
        raise ParameterError("duration_s: give a duration, or max_velocity_mm_s and max_acceleration_mm_s2")
    v_max = _finite_positive_vector("max_velocity_mm_s", max_velocity_mm_s)
    a_max = _finite_positive_vector("max_acceleration_mm_s2", max_acceleration_mm_s2)
    if profile == "scurve":
        if max_jerk_mm_s3 is None:
            raise ParameterError("max_jerk_mm_s3: an scurve planned from limits needs a jerk limit")
        j_max = _finite_positive_vector("max_jerk_mm_s3", max_jerk_mm_s3)
    else:
        j_max = np.full(3, np.inf)

    if np.all(distance == 0.0):
        shape = Shape("cycloidal") if profile == "cycloidal" else _symmetric_shape(profile, accel_fraction, 0.0)
        return Move(start, target, 1e-3, shape, t0_s)

    if profile == "cycloidal":
        shape = Shape("cycloidal")
    else:
        # The axis that needs longest sets the shape; the others are stretched to fit it.
        plans = [
            _time_optimal(float(distance[i]), float(v_max[i]), float(a_max[i]), float(j_max[i]))
            if distance[i] > MIN_DISTANCE_MM
            else (0.0, accel_fraction, 0.0)
            for i in range(3)
        ]
        lead = int(np.argmax([p[0] for p in plans]))
        _, fa, fj = plans[lead]
        shape = _symmetric_shape(profile, fa, fj if profile == "scurve" else 0.0)
    sv, sa, sj = shape.peaks()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        need = [distance * sv / v_max, np.sqrt(distance * sa / a_max)]
        if profile == "scurve" or (profile == "cycloidal" and np.all(np.isfinite(j_max))):
            need.append(np.cbrt(distance * sj / j_max))
    duration = float(np.max(np.nan_to_num(np.stack(need), nan=0.0)))
    if not duration <= MAX_DURATION_S:
        raise ParameterError(
            f"max_velocity_mm_s: these limits make the move take {duration:.4g} s, above {MAX_DURATION_S:g} s"
        )
    # Guard against round-off making an axis exceed its limit by a hair; a tiny move still takes
    # at least MIN_DURATION_S, so that its peaks stay finite.
    return Move(start, target, max(duration * (1.0 + 1e-9), MIN_DURATION_S), shape, t0_s)


@dataclass(frozen=True)
class MoveSequence:
    """Moves run back to back (each may start after the previous one ends, never before)."""

    moves: tuple[Move, ...]

    def __post_init__(self) -> None:
        if not self.moves:
            raise ParameterError("moves: a sequence needs at least one move")
        for k in range(1, len(self.moves)):
            prev, move = self.moves[k - 1], self.moves[k]
            if move.t0_s < prev.end_s - 1e-12:
                raise ParameterError(f"moves[{k}].t0_s: {move.t0_s} starts before moves[{k - 1}] ends at {prev.end_s}")
            if not np.allclose(move.start_mm, prev.target_mm):
                raise ParameterError(f"moves[{k}].start_mm: {move.start_mm.tolist()} is not where moves[{k - 1}] ends")

    @property
    def end_s(self) -> float:
        return self.moves[-1].end_s

    def sample(self, t_s: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Desired position, velocity and acceleration, as :meth:`Move.sample`."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        x, v, a = self.moves[0].sample(t)
        for move in self.moves[1:]:
            later = t >= move.t0_s
            if np.any(later):
                xm, vm, am = move.sample(t[later])
                x[later], v[later], a[later] = xm, vm, am
        if np.ndim(t_s) == 0:
            return x[0], v[0], a[0]
        return x, v, a


def back_and_forth(
    distance_mm: float, move_s: float, dwell_s: float, repeats: int, profile: Profile = "cycloidal"
) -> MoveSequence:
    """A sequence of ``repeats`` out-and-back moves of ``distance_mm`` on all axes."""
    moves: list[Move] = []
    t = 0.0
    here = np.zeros(3)
    for k in range(2 * repeats):
        there = np.full(3, distance_mm) if k % 2 == 0 else np.zeros(3)
        moves.append(plan_move(here, there, profile, duration_s=move_s, t0_s=t))
        t += move_s + dwell_s
        here = there
    return MoveSequence(tuple(moves))


@dataclass(frozen=True)
class StopRamp:
    """A controlled stop from a moving reference: constant deceleration, all axes together.

    From position ``start_mm`` and velocity ``velocity_mm_s`` (shape (3,)) at ``t0_s``, every
    axis decelerates uniformly to rest at the same instant, so the axes stay synchronised while
    stopping.  The stop takes ``max_i |v_i| / a_i`` with ``a_i`` the deceleration limit per axis.
    """

    start_mm: FloatArray
    velocity_mm_s: FloatArray
    duration_s: float
    t0_s: float

    @property
    def end_s(self) -> float:
        return self.t0_s + self.duration_s

    @property
    def target_mm(self) -> FloatArray:
        return self.start_mm + 0.5 * self.velocity_mm_s * self.duration_s

    def sample_into(self, out: FloatArray, t_s: float) -> None:
        """:meth:`sample` at one instant ``t_s`` [s] into ``out`` (3, 3), as :meth:`Move.sample_into`."""
        if self.duration_s > 0.0:
            # One instant (the live loop, braking): compiled, the same operations as the array path's.
            stop_ramp_sample(out, self.start_mm, self.velocity_mm_s, self.duration_s, self.t0_s, self.end_s, t_s)
        else:
            out[0] = self.start_mm
            out[1:] = 0.0

    def sample(self, t_s: FloatArray | float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Desired position [mm], velocity [mm/s], acceleration [mm/s²], as :meth:`Move.sample`."""
        if _is_instant(t_s) and self.duration_s > 0.0:
            out = np.empty((3, 3))
            self.sample_into(out, float(t_s))
            return out[0], out[1], out[2]
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        if self.duration_s <= 0.0:
            x = np.broadcast_to(self.start_mm, (t.size, 3)).copy()
            zeros = np.zeros((t.size, 3))
            return (x[0], zeros[0], zeros[0].copy()) if np.ndim(t_s) == 0 else (x, zeros, zeros.copy())
        tau = np.clip(t - self.t0_s, 0.0, self.duration_s)[:, None]
        decel = self.velocity_mm_s / self.duration_s
        x = self.start_mm + self.velocity_mm_s * tau - 0.5 * decel * tau**2
        v = self.velocity_mm_s - decel * tau
        active = ((t >= self.t0_s) & (t < self.end_s))[:, None]
        a = np.where(active, -decel, 0.0)
        if np.ndim(t_s) == 0:
            return x[0], v[0], a[0]
        return x, v, a


def plan_stop(
    position_mm: object,
    velocity_mm_s: object,
    deceleration_mm_s2: object,
    t0_s: float,
    *,
    max_deceleration_mm_s2: object = None,
    lower_mm: object = None,
    upper_mm: object = None,
) -> StopRamp:
    """A synchronised stop from ``velocity_mm_s`` (each (3,)), all axes at rest at one instant.

    The lead axis decelerates at ``deceleration_mm_s2`` (per axis, or one for all).  With
    ``lower_mm``/``upper_mm`` the stop is shortened as needed to come to rest inside them, never
    beyond ``max_deceleration_mm_s2``: when even that cannot stop inside, the ramp at the
    maximum is returned and ends outside (the caller's limit check then trips).
    """
    x = np.asarray(position_mm, dtype=np.float64).reshape(3)
    v = np.asarray(velocity_mm_s, dtype=np.float64).reshape(3)
    a = _finite_positive_vector("deceleration_mm_s2", deceleration_mm_s2)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
        raise ParameterError("plan_stop: position and velocity must be finite")
    duration = float(np.max(np.abs(v) / a))
    if lower_mm is not None and upper_mm is not None:
        lo = np.asarray(lower_mm, dtype=np.float64).reshape(3)
        hi = np.asarray(upper_mm, dtype=np.float64).reshape(3)
        # A stop of duration T travels v·T/2: the room ahead of each moving axis bounds T.
        room = np.where(v > 0, hi - x, x - lo)
        # An axis slower than 1 nm/s travels nothing in any stop; below that room/|v| can
        # overflow (a denormal velocity) and it would only say "no bound".
        moving = np.abs(v) > 1e-6
        if np.any(moving):
            longest = float(np.min(2.0 * np.maximum(room[moving], 0.0) / np.abs(v[moving])))
            duration = min(duration, longest)
    if max_deceleration_mm_s2 is not None:
        a_max = _finite_positive_vector("max_deceleration_mm_s2", max_deceleration_mm_s2)
        duration = max(duration, float(np.max(np.abs(v) / a_max)))
    return StopRamp(x.copy(), v.copy(), duration, t0_s)


def jog_step(
    position_mm: FloatArray,
    velocity_mm_s: float,
    target_velocity_mm_s: float,
    acceleration_mm_s2: float,
    dt_s: float,
    lower_mm: FloatArray,
    upper_mm: FloatArray,
) -> tuple[FloatArray, float, float]:
    """One sample of a synchronised jog: every axis moves by the same amount.

    The common velocity [mm/s] ramps toward ``target_velocity_mm_s`` at ``acceleration_mm_s2``,
    except that it ramps to rest early enough to stop inside ``[lower_mm, upper_mm]`` (shape (3,)
    each) on every axis.  Returns (next position (3,) [mm], next velocity [mm/s], the
    acceleration used [mm/s²]).  Pure: the caller keeps the state, one call per sample.
    """
    v = velocity_mm_s
    step = acceleration_mm_s2 * dt_s

    def toward(target: float) -> float:
        return target if abs(target - v) <= step else v + math.copysign(step, target - v)

    target = 0.0 if target_velocity_mm_s * v < 0.0 else target_velocity_mm_s  # reversing passes through rest
    v_next = toward(target)
    if v_next != 0.0:
        # Decided on the state after this sample, not the one before it: from there the jog must
        # still stop inside at ``acceleration_mm_s2``, with one sample to spare.  Judged on the
        # state before, a jog still accelerating toward a limit passed its braking point by up to
        # a sample's travel, reached the limit still moving, and a stop from there ran past it.
        room = float(np.min(upper_mm - position_mm)) if v_next > 0 else float(np.min(position_mm - lower_mm))
        travel = abs(0.5 * (v + v_next) * dt_s)
        if room - travel <= v_next * v_next / (2.0 * acceleration_mm_s2) + abs(v_next) * dt_s:
            v_next = toward(0.0)
    a = (v_next - v) / dt_s
    x_next = position_mm + 0.5 * (v + v_next) * dt_s
    return np.minimum(np.maximum(x_next, lower_mm), upper_mm), v_next, a
