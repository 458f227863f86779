"""The one place that turns a refusal into an HTTP status.

The machine and the service refuse with a :class:`~server.machine.refusal.Reason`; what status
that is on the wire is the API's business alone.  The service is handed :func:`http_status` at
construction, so that the refusal audit records the status the client was answered with.
"""

from __future__ import annotations

from arcsync_core.errors import ArcsyncError
from server.machine.refusal import Reason
from server.service.storage import NotFound

HTTP_STATUS: dict[Reason, int] = {
    Reason.CONFLICT: 409,
    Reason.INVALID: 422,
    Reason.NOT_FOUND: 404,
    Reason.UNAVAILABLE: 503,
    Reason.INSUFFICIENT_STORAGE: 507,
    Reason.FAILED: 500,
}


def http_status(reason: Reason) -> int:
    """The HTTP status a refusal of ``reason`` is answered with."""
    return HTTP_STATUS[reason]


def status_of(exc: ArcsyncError) -> int:
    """The status of any refusal raised behind a route: its reason's, 404 for a missing stored
    record, else 422 (a value the core refused: out of its bounds)."""
    reason = getattr(exc, "reason", None)
    if isinstance(reason, Reason):
        return HTTP_STATUS[reason]
    return 404 if isinstance(exc, NotFound) else 422
