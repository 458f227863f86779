"""The app's exception handlers: every refusal as a JSON ``detail``, and the edge's refusals audited.

The status of a refusal comes from :mod:`server.api.refusals` (its reason's), never from here;
what this module adds is the body (a request that failed validation also gets pydantic's
``errors``) and the audit of writes refused before they reached the service: a body or
parameter that failed validation, a 401, a route's own 4xx.
"""

from __future__ import annotations

import contextlib
import json
from typing import Any

from fastapi import Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from arcsync_core.errors import ArcsyncError
from server.api.deps import actor_of
from server.api.refusals import http_status, status_of
from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.requests import describe_errors
from server.service.service import Service

WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
"""Methods whose refusals at the edge are audited."""


async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    """A body or parameter that failed validation: what failed in one line, and pydantic's errors."""
    detail = describe_errors(exc.errors())
    status = http_status(Reason.INVALID)
    if request.method in WRITE_METHODS:
        await run_in_threadpool(audit_edge_refusal, request, status, detail, exc.body)
    return JSONResponse(
        {
            "detail": detail,
            "errors": json.loads(
                json.dumps([{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()])
            ),
        },
        status,
    )


async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
    """An HTTP error (a 401 at the door, a 404 of an unknown path, ...), as FastAPI answers it."""
    # A write refused at the door (401) is audited, aggregated and without its body (see
    # server.service.audit); other HTTP errors of writes (a route's own 4xx) are audited whole.
    if request.method in WRITE_METHODS and exc.status_code >= 400:
        if exc.status_code == 401:
            audit_edge_refusal(request, 401, str(exc.detail), None)  # counted; written once per window
        else:
            await run_in_threadpool(audit_edge_refusal, request, exc.status_code, str(exc.detail), None)
    return await http_exception_handler(request, exc)


async def service_error(request: Request, exc: ServiceError) -> JSONResponse:
    """A refusal of the service (audited there): its reason's status."""
    return JSONResponse({"detail": exc.detail}, http_status(exc.reason))


async def arcsync_error(request: Request, exc: ArcsyncError) -> JSONResponse:
    """Any other refusal raised behind a route (a stored record missing, a value the core refused)."""
    return JSONResponse({"detail": str(exc)}, status_of(exc))


def audit_edge_refusal(request: Request, status: int, detail: str, body: Any) -> None:
    """Audit a write refused before it reached the service: a body or parameter that failed
    validation (with the body, as sent), or a 401 (aggregated, without the body: it is anyone's).
    A refusal that cannot be written must not turn the answer into a 500."""
    svc: Service | None = getattr(request.app.state, "svc", None)
    if svc is None:
        return
    what = f"{request.method} {request.url.path}"
    with contextlib.suppress(Exception):
        actor = actor_of(svc, request)
        if actor is None:
            client = request.client.host if request.client is not None else "unknown"
            svc.refusals.unauthorized(client, request.method, request.url.path, status)
        else:
            svc.refusals.refused(what, actor, detail, status, body)
