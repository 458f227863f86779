"""Moves as the machine queues them: point-to-point moves, and identification excitations."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from arcsync_core.identification import Excitation, ExcitationMove
from arcsync_core.trajectory import Move, plan_move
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
