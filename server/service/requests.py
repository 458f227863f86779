"""The requests the service acts on, validated before they reach it (pydantic, no web framework).

REST hands these to the service as the bodies of its write endpoints (``server.api`` parses them,
and documents them in its OpenAPI schema); the console builds the same ones from its controls, so
both are held to the same bounds.  Per-axis values are lists of exactly three finite numbers;
unknown fields are refused.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from arcsync_core.registry import CONTROLLER_NAMES
from arcsync_core.registry import ControllerName as ControllerName  # re-exported: the registered names
from server.machine.moves import MIN_SPEED_LIMIT_MM_S  # the machine's floor, checked here first
from server.machine.trace import TRACE_COLUMNS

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
        if err["type"] == "json_invalid":
            # FastAPI puts the character's position where a field would be: say what it is.
            at = next((p for p in err["loc"][1:] if isinstance(p, int)), None)
            why = (err.get("ctx") or {}).get("error", err["msg"])
            messages.append(f"{whole}: not valid JSON{f' at character {at}' if at is not None else ''}: {why}")
            continue
        loc = ".".join(str(p) for p in err["loc"] if p not in ("body", "query"))
        shown = "" if err["type"] == "missing" else f" {err.get('input')!r}:"
        kind = str(err["type"])
        wrong_type = kind.endswith("_type") or (kind == "literal_error" and not isinstance(err.get("input"), str))
        got = f" (got {json_type(err.get('input'))})" if wrong_type else ""
        messages.append(f"{loc or whole}:{shown} {err['msg']}{got}")
    return "; ".join(messages)


def json_type(value: object) -> str:
    """The JSON type of a parsed value, as a client wrote it: ``string``, ``boolean``, ``number``..."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int | float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list | tuple):
        return "array"
    if isinstance(value, dict):
        return "object"
    return type(value).__name__


# Every request refuses unknown fields, and takes each value as the type it is: strict mode, so
# no string becomes a number ("5"), no boolean a number (true as 1) and nothing a boolean ("yes",
# 1); an integer stays a valid number.  A motion API must mean what it was sent.  (No docstring
# here or on the bodies without one: pydantic puts a model's docstring in the OpenAPI document.)
class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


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


MAX_JUMP_MM = 1000.0
"""Largest injected encoder jump [mm], either way."""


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
    # An encoder jump of up to a metre either way: beyond any travel, and still a number the
    # loop's arithmetic and the trace can carry (1e308 was taken, and overflowed downstream).
    jump_mm: Annotated[float, Field(ge=-MAX_JUMP_MM, le=MAX_JUMP_MM, allow_inf_nan=False)] = 1.0
    emcy_code: Annotated[int, Field(ge=0x1000, le=0xFFFF)] | None = None
    cycles: Annotated[int, Field(ge=1, le=100_000)] | None = None


class JogCommand(Strict):
    """``POST /api/jog``: move all axes together while renewed; ``direction`` 0 releases.

    Each request keeps the jog going for ``hold_s`` (the dead-man interval): a client holding a
    button renews it faster than that, and when the renewals stop the axes ramp to rest.
    """

    # An integer in [-1, 1], not Literal[-1, 0, 1]: a literal compares by value, and true == 1.
    direction: Annotated[int, Field(ge=-1, le=1)]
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


class ConfigSave(Strict):
    """``POST /api/config/save``: write the gains, limits and estimator in force to a new YAML file
    beside the start-up config; ``file_name`` a plain ``.yaml`` name (none: one with the time)."""

    file_name: (
        Annotated[str, Field(min_length=6, max_length=105, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*\.yaml$")] | None
    ) = None


SegmentDuration = Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)]


class ProgramMove(Strict):
    kind: Literal["move"]
    targets_mm: PerAxis
    profile: Literal["cycloidal", "trapezoidal", "scurve"] = "cycloidal"
    duration_s: SegmentDuration


class ProgramDwell(Strict):
    kind: Literal["dwell"]
    duration_s: SegmentDuration


MAX_PROGRAM_SEGMENTS = 1000
"""Most segments in one cycle of a program."""
MAX_PROGRAM_CYCLES = 100_000
"""Most cycles of one program (the reference move there and back, 100,000 times, is ~2.5 days)."""


class ProgramCreate(Strict):
    """``POST /api/programs``: ``segments`` (moves to absolute targets and dwells, each with its
    duration [s]) run ``cycles`` times through the move queue; checked whole before anything moves."""

    segments: Annotated[
        list[Annotated[ProgramMove | ProgramDwell, Field(discriminator="kind")]],
        Field(min_length=1, max_length=MAX_PROGRAM_SEGMENTS),
    ]
    cycles: Annotated[int, Field(ge=1, le=MAX_PROGRAM_CYCLES)] = 1
    name: Annotated[str, Field(max_length=100)] | None = None


if TYPE_CHECKING:
    TraceColumnName = str
else:
    TraceColumnName = Literal[TRACE_COLUMNS]  # every trace column, by name (an enum in the schema)

MAX_PRE_TRIGGER_S = 2.0
"""Longest pre-trigger time [s] (the trip record keeps as much)."""
MAX_POST_TRIGGER_S = 10.0
"""Longest post-trigger time [s]."""


class ScopeArm(Strict):
    """``POST /api/scope``: arm a capture.  ``trigger`` ``level``: ``channel`` (a trace column)
    crossing ``level`` (in the column's unit) on ``edge``; or ``move_start``, ``trip``, ``estop``
    (no channel, no level: checked by the scope, which names the field).  ``pre_trigger_s`` and
    ``post_trigger_s``: rows kept before and after the trigger's row; ``mode`` ``single`` disarms
    after one capture, ``repeat`` arms again."""

    trigger: Literal["level", "move_start", "trip", "estop"] = "level"
    channel: TraceColumnName | None = None
    level: Finite | None = None
    edge: Literal["rising", "falling", "either"] = "rising"
    pre_trigger_s: Annotated[float, Field(ge=0, le=MAX_PRE_TRIGGER_S, allow_inf_nan=False)] = 0.05
    post_trigger_s: Annotated[float, Field(ge=0, le=MAX_POST_TRIGGER_S, allow_inf_nan=False)] = 0.2
    mode: Literal["single", "repeat"] = "single"
