"""The API's own request and response shapes (pydantic), beside the service's request bodies.

The bodies the service acts on (moves, gains, jog, identification, experiments, faults) live in
:mod:`server.service.requests`, which the console builds too; here is only what the HTTP API
alone needs: path ids, the error body and the documented error statuses, the controller switch
and the telemetry WebSocket's subscription.  Unknown fields are refused.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, get_args

from fastapi import Path as PathParam
from pydantic import BaseModel, Field

from server.api.refusals import HTTP_STATUS
from server.machine.refusal import Reason
from server.service.requests import ControllerName, Strict

MAX_BODY_BYTES = 64 * 1024
"""The body limit [bytes] the API was written for: the default of ``server.limits.max_body_bytes``."""
MAX_PROGRAM_STEPS = 10_000
"""Bound on the steps of one motion program (a later issue's endpoint): as many as the move queue holds."""
MAX_ID = 2**62  # SQLite integers are 64-bit; larger ids cannot exist
Id = Annotated[int, PathParam(ge=1, le=MAX_ID)]
TelemetryField = Literal[
    "desired_mm",
    "measured_mm",
    "velocity_mm_s",
    "tracking_error_mm",
    "sync_error_mm",
    "command_v",
    "estimates",
]
TELEMETRY_FIELDS: tuple[str, ...] = get_args(TelemetryField)
"""What a telemetry message may carry, per axis (``estimates``: axis × (θ1, θ2, d))."""


class ErrorBody(BaseModel):
    """Every 4xx/5xx answer: ``detail`` names the field, the value and the bound."""

    detail: str
    errors: list[dict[str, Any]] | None = None


UNAUTHORIZED = 401
"""A write without a valid token (an HTTP matter, not a refusal of the service)."""
CONTENT_TOO_LARGE = 413
"""A body above the limit, refused before it is read (an HTTP matter too)."""

DOCUMENTED_STATUSES = sorted(
    {UNAUTHORIZED, CONTENT_TOO_LARGE}
    | {status for reason, status in HTTP_STATUS.items() if reason is not Reason.FAILED}
)
"""The error statuses every endpoint documents: the two at the door, and every refusal's but a
failure's (a 500 is not an answer a client can act on)."""

ERRORS: dict[int | str, dict[str, Any]] = {code: {"model": ErrorBody} for code in DOCUMENTED_STATUSES}


class ControllerPut(Strict):
    controller: ControllerName


class TelemetrySubscribe(Strict):
    rate_hz: Annotated[float, Field(ge=1, le=100, allow_inf_nan=False)] = 10.0
    fields: list[TelemetryField] | None = None
