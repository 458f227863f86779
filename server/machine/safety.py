"""Safety limits: the per-axis interlocks the machine checks every period and every move against.

Built from the config's ``safety`` section by :func:`safety_limits`; the machine holds one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from arcsync_core.feasibility import WorstPlant, feedforward_peak_v, shortest_duration_s
from arcsync_core.identification import ExcitationMove
from arcsync_core.kernel.period_kernel import (
    FULL_SPEED,
    MEASURED_HIGH,
    MEASURED_LOW,
    N_BOUNDS,
    REFERENCE_HIGH,
    REFERENCE_LOW,
    REST,
    SPAN,
    SPEED_LIMIT,
    SYNC_TRIP,
)
from arcsync_core.trajectory import Move, StopRamp, plan_stop
from server.config import ArcsyncConfig
from server.machine.refusal import CommandRefused, Reason

FloatArray = NDArray[np.float64]

MIN_MOVE_PERIODS = 5
"""Shortest move the machine accepts, in periods: a move must at least be sampled a few times."""


@dataclass(frozen=True)
class SafetyLimits:
    """Per-axis interlocks, shape (3,) each; see ``server.config.SafetyConfig``.

    Every comparison here is written so that NaN fails it (``not x <= limit``): a NaN peak or
    position is a refusal, never a pass.
    """

    soft_min_mm: FloatArray
    soft_max_mm: FloatArray
    following_error_at_rest_mm: FloatArray
    following_error_at_speed_mm: FloatArray
    full_speed_mm_s: FloatArray
    sync_error_trip_mm: float
    max_velocity_mm_s: FloatArray
    max_acceleration_mm_s2: FloatArray
    stop_deceleration_mm_s2: FloatArray
    soft_limit_margin_mm: FloatArray = field(default_factory=lambda: np.full(3, 0.5))
    overspeed_margin_mm_s: FloatArray = field(default_factory=lambda: np.full(3, 20.0))
    feedforward_share: float = 0.9
    nominal_margin: float = 1.5
    max_move_duration_s: float = 3600.0
    estop_category: int = 1
    brake_timeout_s: float = 0.5
    max_queued_moves: int = 10_000

    @cached_property
    def bounds(self) -> PeriodBounds:
        """The per-period interlock bounds (:class:`PeriodBounds`), computed once
        per limits object (a changed limit is a new object: the dataclass is frozen)."""
        return PeriodBounds.of(self)

    def following_limit_mm(self, desired_velocity_mm_s: FloatArray) -> FloatArray:
        """The following-error trip per axis, linear in speed from the at-rest to the full-speed value."""
        share = np.minimum(1.0, np.abs(desired_velocity_mm_s) / self.full_speed_mm_s)
        rest, speed = self.following_error_at_rest_mm, self.following_error_at_speed_mm
        return rest + (speed - rest) * share

    def check_move(self, move: Move | ExcitationMove, sample_period_s: float = 0.0) -> None:
        """Refuse a move whose path leaves the soft limits, whose peaks exceed the limits, or
        whose duration is under ``MIN_MOVE_PERIODS`` periods or over ``max_move_duration_s``."""
        low, high = move.extent_mm()
        excitation = isinstance(move, ExcitationMove)
        floor_s = MIN_MOVE_PERIODS * sample_period_s
        if not excitation and not (floor_s <= move.duration_s <= self.max_move_duration_s):
            raise CommandRefused(
                f"duration_s: {move.duration_s:.6g} s must be in [{floor_s:g}, "
                f"{self.max_move_duration_s:g}] s ({MIN_MOVE_PERIODS} periods at least)",
                Reason.INVALID,
            )
        for axis in range(3):
            lo, hi = float(self.soft_min_mm[axis]), float(self.soft_max_mm[axis])
            if excitation and not (lo <= low[axis] and high[axis] <= hi):
                raise CommandRefused(
                    f"excitation[{axis}]: its path [{low[axis]:.4g}, {high[axis]:.4g}] mm leaves "
                    f"the soft limits [{lo}, {hi}] mm",
                    Reason.INVALID,
                )
            for name, point in (("start", move.start_mm), ("targets_mm", move.target_mm)):
                x = float(point[axis])
                if not lo <= x <= hi:
                    raise CommandRefused(
                        f"{name}[{axis}]: {x} mm is outside the soft limits [{lo}, {hi}] mm", Reason.INVALID
                    )
        v_peak, a_peak, _ = move.peaks()
        what = "the excitation" if excitation else f"duration_s: {move.duration_s:.6g} s"
        for axis in range(3):
            if not v_peak[axis] <= self.max_velocity_mm_s[axis] * (1 + 1e-9):
                raise CommandRefused(
                    f"{what} makes axis {axis} reach {v_peak[axis]:.4g} mm/s, "
                    f"above its limit {self.max_velocity_mm_s[axis]:g} mm/s",
                    Reason.INVALID,
                )
            if not a_peak[axis] <= self.max_acceleration_mm_s2[axis] * (1 + 1e-9):
                raise CommandRefused(
                    f"{what} makes axis {axis} reach {a_peak[axis]:.4g} mm/s², "
                    f"above its limit {self.max_acceleration_mm_s2[axis]:g} mm/s²",
                    Reason.INVALID,
                )

    def check_feasible(self, move: Move, plant: WorstPlant, command_limit_v: float) -> None:
        """Refuse a move whose worst-plant feed-forward exceeds ``feedforward_share`` of the command
        limit on any axis, naming the axis, the peak, the budget and the shortest duration that passes."""
        budget_v = self.feedforward_share * command_limit_v
        peak_v = feedforward_peak_v(move, plant)
        over = np.nonzero(~(peak_v <= budget_v))[0]
        if over.size:
            # Name the axis that needs most (NaN first: it is the least explicable).
            axis = int(over[np.argmax(np.nan_to_num(peak_v[over], nan=np.inf))])
            shortest = shortest_duration_s(move, plant, np.full(3, budget_v))
            hint = (
                f"; the shortest duration_s that passes is {shortest * 1.001:.4g} s"
                if math.isfinite(shortest)
                else "; friction alone uses up the budget"
            )
            raise CommandRefused(
                f"duration_s: {move.duration_s:.6g} s needs a peak command of {peak_v[axis]:.3g} V on axis "
                f"{axis} for the worst plant of the box (θ1 {plant.theta1_v_s2_mm[axis]:.4g}, "
                f"θ2 {plant.theta2_v_s_mm[axis]:.4g}, |d| {plant.friction_v[axis]:.3g} V), above "
                f"{self.feedforward_share:g} × {command_limit_v:g} V = {budget_v:.3g} V{hint}",
                Reason.INVALID,
            )

    def stop_deceleration(self, move: Move | ExcitationMove | StopRamp | None) -> FloatArray:
        """The deceleration [mm/s²] per axis of a controlled stop of ``move``: never gentler than
        the move's own peak (nor than ``stop_deceleration_mm_s2``), never above the acceleration limit."""
        decel = self.stop_deceleration_mm_s2.copy()
        if isinstance(move, Move | ExcitationMove):
            _, a_peak, _ = move.peaks()
            decel = np.maximum(decel, np.nan_to_num(np.asarray(a_peak, dtype=np.float64), nan=0.0))
        result: FloatArray = np.minimum(decel, self.max_acceleration_mm_s2)
        return result

    def plan_stop(
        self, position_mm: FloatArray, velocity_mm_s: FloatArray, deceleration_mm_s2: FloatArray, t0_s: float
    ) -> StopRamp:
        """A synchronised stop from (position, velocity) that ends inside the soft limits, using up
        to the acceleration limit if the room ahead needs it."""
        return plan_stop(
            position_mm,
            velocity_mm_s,
            deceleration_mm_s2,
            t0_s,
            max_deceleration_mm_s2=self.max_acceleration_mm_s2,
            lower_mm=self.soft_min_mm,
            upper_mm=self.soft_max_mm,
        )

    def inside_soft_limits(self, position_mm: FloatArray, margin_mm: FloatArray | float) -> int | None:
        """The first axis whose ``position_mm`` is beyond a soft limit by more than ``margin_mm``
        (or not finite), else None."""
        inside = (position_mm >= self.soft_min_mm - margin_mm) & (position_mm <= self.soft_max_mm + margin_mm)
        outside = np.nonzero(~inside)[0]
        return int(outside[0]) if outside.size else None


Floats3 = tuple[float, float, float]


def _floats3(values: FloatArray | float) -> Floats3:
    a, b, c = np.broadcast_to(np.asarray(values, dtype=np.float64), (3,)).tolist()
    return (a, b, c)


@dataclass(frozen=True)
class PeriodBounds:
    """The bounds of the interlocks checked every period, per axis as plain floats, each computed
    with the same floating-point operations, in the same order, as :class:`SafetyLimits`' numpy
    checks (so a value passes here exactly when it passes there).

    numpy spends about a microsecond on each call before it computes anything, and a period's
    checks made some twenty such calls on 3-element arrays; the loop screens with these bounds in
    compiled code (:attr:`packed`) and calls the numpy checks only when a screen fails (they then
    name the trip).
    """

    reference_low_mm: Floats3
    """soft_min_mm - 1e-6: the reference's lower bound (``check_reference``)."""
    reference_high_mm: Floats3
    measured_low_mm: Floats3
    """soft_min_mm - soft_limit_margin_mm: the measured position's lower bound."""
    measured_high_mm: Floats3
    rest_mm: Floats3
    """following_error_at_rest_mm."""
    span_mm: Floats3
    """following_error_at_speed_mm - following_error_at_rest_mm."""
    full_speed_mm_s: Floats3
    sync_trip_mm: float
    speed_limit_mm_s: Floats3
    """max_velocity_mm_s + overspeed_margin_mm_s."""
    screens: bool
    """Whether the float screens may run: a zero full speed divides by zero in Python (numpy
    gives inf), so then every period takes the numpy checks."""

    @cached_property
    def packed(self) -> FloatArray:
        """These bounds as the compiled screens take them, (N_BOUNDS, 3), rows named in
        :mod:`arcsync_core.kernel.period_kernel` (the sync-error trip repeated per axis).  Built
        once per bounds object; the kernel only reads it."""
        packed = np.empty((N_BOUNDS, 3))
        packed[REFERENCE_LOW] = self.reference_low_mm
        packed[REFERENCE_HIGH] = self.reference_high_mm
        packed[MEASURED_LOW] = self.measured_low_mm
        packed[MEASURED_HIGH] = self.measured_high_mm
        packed[REST] = self.rest_mm
        packed[SPAN] = self.span_mm
        packed[FULL_SPEED] = self.full_speed_mm_s
        packed[SPEED_LIMIT] = self.speed_limit_mm_s
        packed[SYNC_TRIP] = self.sync_trip_mm
        return packed

    @staticmethod
    def of(limits: SafetyLimits) -> PeriodBounds:
        return PeriodBounds(
            _floats3(limits.soft_min_mm - 1e-6),
            _floats3(limits.soft_max_mm + 1e-6),
            _floats3(limits.soft_min_mm - limits.soft_limit_margin_mm),
            _floats3(limits.soft_max_mm + limits.soft_limit_margin_mm),
            _floats3(limits.following_error_at_rest_mm),
            _floats3(limits.following_error_at_speed_mm - limits.following_error_at_rest_mm),
            _floats3(limits.full_speed_mm_s),
            float(limits.sync_error_trip_mm),
            _floats3(limits.max_velocity_mm_s + limits.overspeed_margin_mm_s),
            all(f != 0.0 for f in _floats3(limits.full_speed_mm_s)),
        )


def safety_limits(cfg: ArcsyncConfig) -> SafetyLimits:
    """The loop's interlocks from the config."""
    s = cfg.safety
    return SafetyLimits(
        np.asarray(s.soft_min_mm),
        np.asarray(s.soft_max_mm),
        np.asarray(s.following_error_at_rest_mm),
        np.asarray(s.following_error_at_speed_mm),
        np.asarray(s.full_speed_mm_s),
        s.sync_error_trip_mm,
        np.asarray(s.max_velocity_mm_s),
        np.asarray(s.max_acceleration_mm_s2),
        np.asarray(s.stop_deceleration_mm_s2),
        soft_limit_margin_mm=np.asarray(s.soft_limit_margin_mm),
        overspeed_margin_mm_s=np.asarray(s.overspeed_margin_mm_s),
        feedforward_share=s.feedforward_share,
        nominal_margin=s.nominal_margin,
        max_move_duration_s=s.max_move_duration_s,
        estop_category=s.estop_category,
        brake_timeout_s=s.brake_timeout_s,
        max_queued_moves=cfg.loop.max_queued_moves,
    )
