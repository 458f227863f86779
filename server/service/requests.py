"""The requests the service acts on, validated before they reach it (pydantic, no web framework).

REST hands these to the service as the bodies of its write endpoints (``server.api`` parses them,
and documents them in its OpenAPI schema); the console builds the same ones from its controls, so
both are held to the same bounds.  Per-axis values are lists of exactly three finite numbers;
unknown fields are refused.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from arcsync_core.registry import CONTROLLER_NAMES
from arcsync_core.registry import ControllerName as ControllerName  # re-exported: the registered names
from server.machine.moves import MIN_SPEED_LIMIT_MM_S  # the machine's floor, checked here first

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
PerAxis = Annotated[list[Finite], Field(min_length=3, max_length=3)]
PositivePerAxis = Annotated[list[Positive], Field(min_length=3, max_length=3)]
SpeedLimitPerAxis = Annotated[
    list[Annotated[float, Field(ge=MIN_SPEED_LIMIT_MM_S, allow_inf_nan=False)]], Field(min_length=3, max_length=3)
]
PerAxisParam = Annotated[list[PerAxis], Field(min_length=3, max_length=3)]


def describe_errors(errors: Sequence[Mapping[str, Any]], whole: str = "body") -> str:
    """pydantic errors as one line: ``field: value: why`` each (the value left out when missing),
    the request's own ``body``/``query`` prefix dropped, and ``whole`` naming a top-level error."""
    messages = []
    for err in errors:
        loc = ".".join(str(p) for p in err["loc"] if p not in ("body", "query"))
        shown = "" if err["type"] == "missing" else f" {err.get('input')!r}:"
        messages.append(f"{loc or whole}:{shown} {err['msg']}")
    return "; ".join(messages)


# Every request refuses unknown fields.  (No docstring here or on the bodies without one:
# pydantic puts a model's docstring in the OpenAPI document.)
class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class MoveCreate(Strict):
    targets_mm: PerAxis
    profile: Literal["cycloidal", "trapezoidal", "scurve"] = "cycloidal"
    duration_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] | None = None
    max_velocity_mm_s: SpeedLimitPerAxis | None = None
    max_acceleration_mm_s2: PositivePerAxis | None = None
    max_jerk_mm_s3: PositivePerAxis | None = None


class GainsPatch(Strict):
    controller: ControllerName | None = None
    gains: dict[str, PerAxis | PerAxisParam] = Field(min_length=1, max_length=16)


class ExperimentCreate(Strict):
    controllers: Annotated[list[ControllerName], Field(min_length=1, max_length=len(CONTROLLER_NAMES))] = list(
        CONTROLLER_NAMES
    )
    trials: Annotated[int, Field(ge=1, le=1000)] = 10
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0


MAX_TUNING_BUDGET = 5000
MAX_TUNING_WORKERS = 64


class TuningCreate(Strict):
    """``POST /api/tuning``: a campaign on a space file of the config's folder (``tune-*.yaml``, by
    name only: no path from outside reaches the file system), on a local cluster of ``workers``."""

    space: Annotated[str, Field(min_length=10, max_length=128, pattern=r"^tune-[A-Za-z0-9_.-]+\.yaml$")]
    budget: Annotated[int, Field(ge=1, le=MAX_TUNING_BUDGET)] = 100
    trials: Annotated[int, Field(ge=1, le=1000)] = 20
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    workers: Annotated[int, Field(ge=1, le=MAX_TUNING_WORKERS)] = 1


class FaultInject(Strict):
    """``POST /api/sim/faults``: the sim HAL's kinds, and the emulated CANopen drives' (drive_fault
    with an EMCY code, node_loss, heartbeat_loss, late_tpdo for ``cycles`` cycles); on both,
    ``estop_input`` presses the e-stop input and ``estop_release`` releases it."""

    kind: Literal[
        "feedback_loss",
        "encoder_jump",
        "stuck_axis",
        "drive_fault",
        "software_error",
        "node_loss",
        "heartbeat_loss",
        "late_tpdo",
        "estop_input",
        "estop_release",
    ]
    axis: Annotated[int, Field(ge=0, le=2)] | None = None
    jump_mm: Finite = 1.0
    emcy_code: Annotated[int, Field(ge=0x1000, le=0xFFFF)] | None = None
    cycles: Annotated[int, Field(ge=1, le=100_000)] | None = None


class JogCommand(Strict):
    """``POST /api/jog``: move all axes together while renewed; ``direction`` 0 releases.

    Each request keeps the jog going for ``hold_s`` (the dead-man interval): a client holding a
    button renews it faster than that, and when the renewals stop the axes ramp to rest.
    """

    direction: Literal[-1, 0, 1]
    speed_mm_s: Annotated[float, Field(gt=0, le=50, allow_inf_nan=False)] = 10.0
    hold_s: Annotated[float, Field(gt=0, le=2, allow_inf_nan=False)] = 0.3


class IdentifyRequest(Strict):
    """``POST /api/identify``: run an excitation on the live machine and fit each axis.

    ``n_strokes`` cruises in alternating directions (even: it ends where it began);
    ``command_fraction`` of the command limit is what the feed-forward of the worst plant in the
    controller's box may use (the rest is headroom for feedback); ``apply`` applies the result
    as soon as it is fitted (as ``POST /api/identify/{id}/apply``).
    """

    n_strokes: Annotated[int, Field(ge=2, le=12, multiple_of=2)] = 4
    command_fraction: Annotated[float, Field(ge=0.2, le=0.9, allow_inf_nan=False)] = 0.7
    apply: bool = False
