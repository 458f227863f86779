"""The service layer's refusal, shared by the modules behind the routes."""

from __future__ import annotations

from arcsync_core.errors import ArcsyncError


class ServiceError(ArcsyncError):
    """A refused request: ``status`` is the HTTP status, the message says why."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


class LoopUnanswered(ServiceError):
    """The loop was sent a command but gave no answer in time: whether it applied it is unknown
    (so a move id sent with it stays used)."""
