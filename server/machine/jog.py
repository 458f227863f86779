"""Hold-to-move jogging of all three axes together: the jog's state, its bounds, and one period of its reference.

The machine owns the :class:`Jog` it runs; this module only says what a jog may ask for and how
its reference advances (``jog_step``: ramps at the stop deceleration, never past the soft limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from arcsync_core.feasibility import WorstPlant
from arcsync_core.trajectory import jog_step
from server.machine.refusal import CommandRefused, Reason
from server.machine.safety import SafetyLimits

FloatArray = NDArray[np.float64]

MAX_JOG_SPEED_MM_S = 50.0
"""Jog speed bound [mm/s]: jogging is for setting up, not for production moves."""
MAX_JOG_HOLD_S = 2.0
"""Longest dead-man interval one renewal may ask for [s]."""


@dataclass
class Jog:
    """A hold-to-move jog of all three axes together (they must stay synchronised).

    It runs while the operator keeps renewing it: each renewal sets ``until_tick`` one dead-man
    interval ahead, and once that passes the jog ramps to rest by itself (a dropped connection
    stops sending renewals).
    """

    direction: int
    speed_mm_s: float
    until_tick: int
    position_mm: FloatArray
    velocity_mm_s: float = 0.0


def check_direction_and_speed(direction: int, speed_mm_s: float) -> None:
    """Refuse a direction other than -1, 0, 1 or a speed outside (0, MAX_JOG_SPEED_MM_S] [mm/s]."""
    if direction not in (-1, 0, 1):
        raise CommandRefused(f"direction: {direction} must be -1, 0 or 1", Reason.INVALID)
    if not (math.isfinite(speed_mm_s) and 0.0 < speed_mm_s <= MAX_JOG_SPEED_MM_S):
        raise CommandRefused(f"speed_mm_s: {speed_mm_s} must be in (0, {MAX_JOG_SPEED_MM_S:g}] mm/s", Reason.INVALID)


def check_followable(speed_mm_s: float, fastest_mm_s: float) -> None:
    """Refuse a jog faster than ``fastest_mm_s`` (:func:`max_jog_speed_mm_s`)."""
    if not speed_mm_s <= fastest_mm_s:
        raise CommandRefused(
            f"speed_mm_s: {speed_mm_s} mm/s is above {fastest_mm_s:.4g} mm/s, the fastest jog "
            "the worst plant of the box follows within the command budget",
            Reason.INVALID,
        )


def check_hold(hold_s: float) -> None:
    """Refuse a dead-man interval outside (0, MAX_JOG_HOLD_S] [s]."""
    if not (math.isfinite(hold_s) and 0.0 < hold_s <= MAX_JOG_HOLD_S):
        raise CommandRefused(f"hold_s: {hold_s} must be in (0, {MAX_JOG_HOLD_S:g}] s", Reason.INVALID)


def max_jog_speed_mm_s(plant: WorstPlant, limits: SafetyLimits, command_limit_v: float) -> float:
    """The fastest jog [mm/s] the worst plant follows within the feed-forward budget (and
    ``MAX_JOG_SPEED_MM_S``): θ2·v + θ1·a + |d| ≤ share × limit at the jog's acceleration."""
    accel = float(np.min(limits.stop_deceleration_mm_s2))
    budget = limits.feedforward_share * command_limit_v
    room = budget - plant.friction_v - plant.theta1_v_s2_mm * accel
    speeds = np.where(room > 0, room / np.maximum(plant.theta2_v_s_mm, 1e-300), 0.0)
    return float(min(MAX_JOG_SPEED_MM_S, float(np.min(speeds))))


def advance(jog: Jog, tick: int, limits: SafetyLimits, dt_s: float) -> tuple[FloatArray, FloatArray, FloatArray, bool]:
    """Advance ``jog`` by one period at ``tick``: the reference of all axes, position [mm], velocity
    [mm/s] and acceleration [mm/s²] (3,) each, and whether the jog has ended (released and at rest)."""
    held = tick < jog.until_tick
    target = jog.direction * jog.speed_mm_s if held else 0.0
    accel = float(np.min(limits.stop_deceleration_mm_s2))
    x, v, a = jog_step(jog.position_mm, jog.velocity_mm_s, target, accel, dt_s, limits.soft_min_mm, limits.soft_max_mm)
    jog.position_mm, jog.velocity_mm_s = x, v
    return x.copy(), np.full(3, v), np.full(3, a), v == 0.0 and not held
