"""Moves as the machine queues them: point-to-point moves and identification excitations, each
planned once when it is queued (:class:`QueuedMove`), and a started move (:class:`ActiveMove`).

A request is planned at t0 = 0 from where the move before it ends, and checked then; when it
starts it is only shifted in time (``retimed``), so a move accepted into the queue runs as planned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from arcsync_core.identification import Excitation, ExcitationMove
from arcsync_core.metrics import MetricsAccumulator
from arcsync_core.trajectory import Move, StopRamp, plan_move
from server.machine.refusal import CommandRefused, Reason

FloatArray = NDArray[np.float64]

MIN_SPEED_LIMIT_MM_S = 0.01
"""Lowest ``max_velocity_mm_s`` a move planned from limits may give [mm/s]: slower is not a move but a
way to park the queue (1e-9 mm/s was accepted); such a move's duration is capped by
``max_move_duration_s`` as well, since the cap applies to the planned duration."""


@dataclass(frozen=True)
class MoveRequest:
    """A move as queued: targets [mm], profile, and a duration or limits."""

    id: int
    targets_mm: tuple[float, float, float]
    profile: str = "cycloidal"
    duration_s: float | None = None
    max_velocity_mm_s: tuple[float, float, float] | None = None
    max_acceleration_mm_s2: tuple[float, float, float] | None = None
    max_jerk_mm_s3: tuple[float, float, float] | None = None

    def plan(self, start_mm: FloatArray, t0_s: float) -> Move:
        if self.duration_s is None and self.max_velocity_mm_s is not None:
            for axis, v in enumerate(self.max_velocity_mm_s):
                if not v >= MIN_SPEED_LIMIT_MM_S:
                    raise CommandRefused(
                        f"max_velocity_mm_s[{axis}]: {v:g} mm/s is below the floor "
                        f"{MIN_SPEED_LIMIT_MM_S:g} mm/s for a move planned from limits",
                        Reason.INVALID,
                    )
        return plan_move(
            start_mm,
            self.targets_mm,
            self.profile,  # type: ignore[arg-type]
            duration_s=self.duration_s,
            max_velocity_mm_s=self.max_velocity_mm_s,
            max_acceleration_mm_s2=self.max_acceleration_mm_s2,
            max_jerk_mm_s3=self.max_jerk_mm_s3,
            t0_s=t0_s,
        )


@dataclass(frozen=True)
class ExcitationRequest:
    """An identification excitation as queued: it starts where the move before it ends.

    ``peak_velocity_mm_s``/``peak_acceleration_mm_s2`` come from :meth:`Excitation.peaks`,
    computed by the service so that the loop never samples the whole profile.
    """

    id: int
    excitation: Excitation
    peak_velocity_mm_s: float
    peak_acceleration_mm_s2: float

    @property
    def targets_mm(self) -> tuple[float, float, float]:
        end = ExcitationMove(self.excitation, 0.0, self.peak_velocity_mm_s, self.peak_acceleration_mm_s2).target_mm
        return (float(end[0]), float(end[1]), float(end[2]))

    def plan(self, start_mm: FloatArray, t0_s: float) -> ExcitationMove:
        """The excitation from ``t0_s``; refused unless the axes stand where it starts."""
        gap = float(np.max(np.abs(np.asarray(start_mm) - self.excitation.start_mm)))
        if gap > 1e-6:
            raise ParameterError(
                f"excitation: the axes are {gap:.4g} mm from its start {self.excitation.start_mm.tolist()} mm"
            )
        return ExcitationMove(self.excitation, t0_s, self.peak_velocity_mm_s, self.peak_acceleration_mm_s2)


AnyRequest = MoveRequest | ExcitationRequest


@dataclass(frozen=True)
class QueuedMove:
    """A request in the queue with its plan: from where the move before it ends, at t0 = 0 [s].

    ``gains_tick`` is the machine's gains tick when the plan was checked: a move whose box changed
    since (``PATCH /api/gains``) is checked again, against the box in force, when it starts.
    """

    request: AnyRequest
    plan: Move | ExcitationMove
    gains_tick: int

    @property
    def id(self) -> int:
        return self.request.id


@dataclass
class ActiveMove:
    """A move that has started: its plan, its metrics so far, and whether it is still recording."""

    request: AnyRequest
    move: Move | ExcitationMove | StopRamp
    started_tick: int
    metrics: MetricsAccumulator
    box: tuple[FloatArray, FloatArray] | None
    trajectory_done: bool = False
    settle_until_s: float = math.inf
    last_tracking: FloatArray = field(default_factory=lambda: np.zeros((1, 3)))
    last_sync: FloatArray = field(default_factory=lambda: np.zeros((1, 3)))
