"""The commands the machine takes, one class each: what crosses the pipe from the API process to the loop.

Each is a frozen dataclass that pickles as it is; the machine's ``handle`` matches on the class.
Values here are already validated at the edge (pydantic), so a command names only what the machine
itself must still check against its state and limits.  An answer is a :data:`Result`: JSON-shaped
(it goes back over the pipe and, mostly unchanged, out as a REST body).
"""

from __future__ import annotations

from dataclasses import dataclass

from arcsync_core.controllers import ControllerKind
from server.machine.moves import ExcitationRequest, MoveRequest

JsonValue = str | int | float | bool | None | list["JsonValue"] | dict[str, "JsonValue"]
Result = dict[str, JsonValue]
"""A command's answer: a JSON object."""


@dataclass(frozen=True)
class Enable:
    """Power the drives and hold where the axes stand (from disabled only)."""


@dataclass(frozen=True)
class Disable:
    """Remove torque; while moving, a controlled stop first."""


@dataclass(frozen=True)
class Estop:
    """Latch the e-stop (category per ``safety.estop_category``)."""


@dataclass(frozen=True)
class Reset:
    """Clear a latched fault or e-stop (→ disabled)."""


@dataclass(frozen=True)
class Stop:
    """Decelerate the running move under control and clear the queue."""


@dataclass(frozen=True)
class QueueMove:
    """Queue one move behind the others."""

    request: MoveRequest


@dataclass(frozen=True)
class CancelMove:
    """Remove a queued (not yet running) move."""

    move_id: int


@dataclass(frozen=True)
class JogAxes:
    """Start, renew or release (``direction`` 0) a hold-to-move jog of all three axes."""

    direction: int
    speed_mm_s: float
    hold_s: float


@dataclass(frozen=True)
class Identify:
    """Queue an identification: a positioning move (None: already at its start), then the excitation."""

    position: MoveRequest | None
    excitation: ExcitationRequest


@dataclass(frozen=True)
class ApplyIdentification:
    """Set θ0, θmin, θmax of every adaptive controller, each (3, 3): axis × (θ1, θ2, d)."""

    theta0: tuple[tuple[float, float, float], ...]
    theta_min: tuple[tuple[float, float, float], ...]
    theta_max: tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class SetController:
    """Switch the active controller (at standstill)."""

    kind: ControllerKind


@dataclass(frozen=True)
class SetGains:
    """Replace some gains of one controller at once: name → per-axis values (or axis × parameter)."""

    kind: ControllerKind
    values: dict[str, list[float] | list[list[float]]]


@dataclass(frozen=True)
class GetGains:
    """The gains of ``kind`` (None: the active controller) in force, with the tick they took effect."""

    kind: ControllerKind | None = None


@dataclass(frozen=True)
class GetStatus:
    """The machine's status document."""


@dataclass(frozen=True)
class ResetPeakFollowingError:
    """Zero the peak following error per axis."""


@dataclass(frozen=True)
class InjectFault:
    """A test fault of the HAL (sim, or the emulated CANopen drives: ``emcy_code``, ``cycles``)."""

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
