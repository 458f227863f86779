"""Why a command was refused, as a reason the API maps to an HTTP status in one place (``server.api.refusals``).

The machine and the service say *why* (the state does not allow it, a value is out of bounds,
nothing of that id exists, ...); only the API knows HTTP.  Every refusal also carries a message
naming the field, the value and the bound.
"""

from __future__ import annotations

from enum import StrEnum

from arcsync_core.errors import ArcsyncError


class Reason(StrEnum):
    """The kinds of refusal; each maps to one HTTP status."""

    CONFLICT = "conflict"
    """The request is well formed but the machine's state does not allow it now (enable while moving)."""
    INVALID = "invalid"
    """A value is out of its bounds, or names what does not exist (a gain, an option)."""
    NOT_FOUND = "not_found"
    """What the request acts on does not exist (a run, a session, a HAL capability)."""
    UNAVAILABLE = "unavailable"
    """The loop cannot answer now (stalled, not started, no telemetry yet)."""
    INSUFFICIENT_STORAGE = "insufficient_storage"
    """The data directory's filesystem is below its free-space floor."""
    FAILED = "failed"
    """The request was sound but carrying it out failed on this side (the loop raised and tripped
    ``loop_error``; a file could not be written)."""


class CommandRefused(ArcsyncError):
    """A command that cannot be carried out in the current state (``Reason.CONFLICT``) or is invalid
    (``Reason.INVALID``), with a message naming the field, the value and the bound."""

    def __init__(self, message: str, reason: Reason = Reason.CONFLICT) -> None:
        super().__init__(message)
        self.reason = reason
