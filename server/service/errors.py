"""The service layer's refusal, shared by the modules behind the routes."""

from __future__ import annotations

from arcsync_core.errors import ArcsyncError
from server.machine.refusal import Reason


class ServiceError(ArcsyncError):
    """A refused request: ``reason`` says why in kind (the API maps it to an HTTP status), the message
    names the field, the value and the bound."""

    def __init__(self, reason: Reason, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


class LoopUnanswered(ServiceError):
    """The loop was sent a command but gave no answer in time: whether it applied it is unknown
    (so a move id sent with it stays used)."""
