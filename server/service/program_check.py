"""A motion program checked whole before anything moves: every segment of every cycle planned and
held to the checks a single move gets when it is queued.

A program is a list of segments (moves to absolute targets, and dwells: a move to where the axes
already are, held under control for its duration) repeated ``cycles`` times.  The targets are
absolute, so the second cycle starts where the first ends and every later cycle plans exactly as
the second: planning the first cycle from the axes' position and the second from the first's end
covers them all.  Each segment is planned with :meth:`MoveRequest.plan` and refused by
:meth:`SafetyLimits.check_move` (soft limits, kinematic limits, duration bounds) and
:meth:`SafetyLimits.check_feasible` (the worst plant of the box in force), the same calls the
machine makes for a queued move (``MachineCore.check_move``).  Here they run in the API process:
a thousand segments checked in the loop would stretch its period.  The machine still checks each
move again as the program queues it, against the box in force then.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ArcsyncError
from arcsync_core.feasibility import WorstPlant
from arcsync_core.trajectory import Move
from server.machine.moves import MoveRequest
from server.machine.refusal import Reason
from server.machine.safety import SafetyLimits
from server.service.errors import ServiceError
from server.service.requests import ProgramDwell, ProgramMove

FloatArray = NDArray[np.float64]
Segment = ProgramMove | ProgramDwell
_LEADING_FIELD = re.compile(r"^([A-Za-z_][\w.\[\]]*)(\s*\([^)]*\))?:\s")


@dataclass(frozen=True)
class PlannedSegment:
    """One segment as it will be queued: its targets [mm] (3; None for a dwell: where the segment
    before it ends, which for the first segment differs between the first cycle and the others),
    profile and duration [s]."""

    index: int
    kind: str
    targets_mm: tuple[float, float, float] | None
    profile: str
    duration_s: float


def check_program(
    segments: Sequence[Segment],
    cycles: int,
    start_mm: FloatArray,
    limits: SafetyLimits,
    plant: WorstPlant,
    command_limit_v: float,
    sample_period_s: float,
) -> list[PlannedSegment]:
    """The segments of one cycle as they will be queued, or a
    refusal (422) naming the segment, the field, the value and the bound of the first that fails.

    ``start_mm`` (3,): where the axes stand; ``cycles``: how many times the list runs."""
    planned: list[PlannedSegment] = []
    here = np.asarray(start_mm, dtype=np.float64).reshape(3)
    for round_ in range(2 if cycles > 1 else 1):
        for index, segment in enumerate(segments):
            if isinstance(segment, ProgramDwell):
                targets = (float(here[0]), float(here[1]), float(here[2]))
                profile = "cycloidal"
            else:
                targets = (segment.targets_mm[0], segment.targets_mm[1], segment.targets_mm[2])
                profile = segment.profile
            request = MoveRequest(0, targets, profile, segment.duration_s)
            try:
                move = request.plan(here, 0.0)
                limits.check_move(move, sample_period_s)
                if isinstance(move, Move):
                    limits.check_feasible(move, plant, command_limit_v)
            except ArcsyncError as exc:
                raise ServiceError(Reason.INVALID, _in_segment(index, round_, str(exc))) from None
            if round_ == 0:
                fixed = None if isinstance(segment, ProgramDwell) else targets
                planned.append(PlannedSegment(index, segment.kind, fixed, profile, segment.duration_s))
            here = np.asarray(move.target_mm, dtype=np.float64)
    return planned


def _in_segment(index: int, round_: int, message: str) -> str:
    """A move's refusal as the program's: ``targets_mm[0]: ...`` becomes ``segments[2].targets_mm[0]: ...``."""
    where = "" if round_ == 0 else " (planned from where the previous cycle ends)"
    m = _LEADING_FIELD.match(message)
    if m is not None:
        return f"segments[{index}].{message}{where}"
    return f"segments[{index}]: {message}{where}"
