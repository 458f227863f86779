"""The machine's refusal of a command."""

from __future__ import annotations

from arcsync_core.errors import ArcsyncError


class CommandRefused(ArcsyncError):
    """A command that cannot be carried out in the current state (HTTP 409) or is invalid (422)."""

    def __init__(self, message: str, status: int = 409) -> None:
        super().__init__(message)
        self.status = status
