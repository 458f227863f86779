"""The commands the machine takes, one class each: what crosses the pipe from the API process to the loop.

Each is a frozen dataclass that pickles as it is; the machine's ``handle`` matches on the class.
Values here are mostly validated at the edge (pydantic), so a command names what the machine
itself must still check against its state and limits (a controller's name comes from the
console's dropdown too, so the machine checks it).  An answer is a :data:`Result`: JSON-shaped
(it goes back over the pipe and, mostly unchanged, out as a REST body).  Each class's ``op`` is
the name a message uses for it (``"queue_move: loop_error: ..."``, ``"loop: no answer to jog"``).

Across the pipe a command travels in a :class:`Request` and comes back as an :class:`Answer`
carrying either the result or a :class:`Refusal` (a reason and the message).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

from server.machine.moves import ExcitationRequest, MoveRequest
from server.machine.refusal import Reason

JsonValue = str | int | float | bool | None | Sequence["JsonValue"] | Mapping[str, "JsonValue"]
"""A JSON value (read-only containers, so that ``list[float]`` is one)."""
Result = dict[str, JsonValue]
"""A command's answer: a JSON object."""
Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
"""A (3, 3) axis × (θ1, θ2, d) table."""


@dataclass(frozen=True)
class Enable:
    """Power the drives and hold where the axes stand (from disabled only)."""

    op: ClassVar[str] = "enable"


@dataclass(frozen=True)
class Disable:
    """Remove torque; while moving, a controlled stop first."""

    op: ClassVar[str] = "disable"


@dataclass(frozen=True)
class Estop:
    """Latch the e-stop (category per ``safety.estop_category``)."""

    op: ClassVar[str] = "estop"


@dataclass(frozen=True)
class Reset:
    """Clear a latched fault or e-stop (→ disabled)."""

    op: ClassVar[str] = "reset"


@dataclass(frozen=True)
class Stop:
    """Decelerate the running move under control and clear the queue."""

    op: ClassVar[str] = "stop"


@dataclass(frozen=True)
class QueueMove:
    """Queue one move behind the others."""

    op: ClassVar[str] = "queue_move"

    request: MoveRequest


@dataclass(frozen=True)
class CancelMove:
    """Remove a queued (not yet running) move."""

    op: ClassVar[str] = "cancel_move"

    move_id: int


@dataclass(frozen=True)
class JogAxes:
    """Start, renew or release (``direction`` 0) a hold-to-move jog of all three axes."""

    op: ClassVar[str] = "jog"

    direction: int
    speed_mm_s: float
    hold_s: float


@dataclass(frozen=True)
class Identify:
    """Queue an identification: a positioning move (None: already at its start), then the excitation."""

    op: ClassVar[str] = "identify"

    position: MoveRequest | None
    excitation: ExcitationRequest


@dataclass(frozen=True)
class ApplyIdentification:
    """Set θ0, θmin, θmax of every adaptive controller, each (3, 3): axis × (θ1, θ2, d)."""

    op: ClassVar[str] = "apply_identification"

    theta0: Matrix3
    theta_min: Matrix3
    theta_max: Matrix3

    @classmethod
    def of(cls, values: Mapping[str, Sequence[Sequence[float]]]) -> ApplyIdentification:
        """From ``{"theta0": ..., "theta_min": ..., "theta_max": ...}``, each 3 rows of 3 values."""
        return cls(_matrix(values["theta0"]), _matrix(values["theta_min"]), _matrix(values["theta_max"]))


def _matrix(rows: Sequence[Sequence[float]]) -> Matrix3:
    r0, r1, r2 = ((float(row[0]), float(row[1]), float(row[2])) for row in rows)
    return (r0, r1, r2)


@dataclass(frozen=True)
class SetController:
    """Switch the active controller (at standstill)."""

    op: ClassVar[str] = "set_controller"

    kind: str


@dataclass(frozen=True)
class SetGains:
    """Replace some gains of one controller at once: name → per-axis values (or axis × parameter)."""

    op: ClassVar[str] = "set_gains"

    kind: str
    values: dict[str, list[float] | list[list[float]]]


@dataclass(frozen=True)
class GetGains:
    """The gains of ``kind`` (None: the active controller) in force, with the tick they took effect."""

    op: ClassVar[str] = "gains"

    kind: str | None = None


@dataclass(frozen=True)
class GetStatus:
    """The machine's status document."""

    op: ClassVar[str] = "status"


@dataclass(frozen=True)
class ResetPeakFollowingError:
    """Zero the peak following error per axis."""

    op: ClassVar[str] = "reset_peak_following_error"


@dataclass(frozen=True)
class InjectFault:
    """A test fault of the HAL (sim, or the emulated CANopen drives: ``emcy_code``, ``cycles``)."""

    op: ClassVar[str] = "inject_fault"

    kind: str
    axis: int | None = None
    jump_mm: float = 1.0
    emcy_code: int | None = None
    cycles: int | None = None


Command = (
    Enable
    | Disable
    | Estop
    | Reset
    | Stop
    | QueueMove
    | CancelMove
    | JogAxes
    | Identify
    | ApplyIdentification
    | SetController
    | SetGains
    | GetGains
    | GetStatus
    | ResetPeakFollowingError
    | InjectFault
)
"""Every command the loop accepts."""


@dataclass(frozen=True)
class Request:
    """A command on its way to the loop, numbered so that its answer can be matched to it."""

    id: int
    command: Command


@dataclass(frozen=True)
class Refusal:
    """Why the machine did not carry a command out: the reason (the API's status) and the message."""

    reason: Reason
    message: str


@dataclass(frozen=True)
class Answer:
    """The loop's answer to :class:`Request` ``id``: the command's result, or its refusal."""

    id: int
    outcome: Result | Refusal
