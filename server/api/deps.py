"""What the routes depend on: the running service, who may write and who did, the scrape registry
and the render caches.

Each is a FastAPI dependency (``Annotated[..., Depends(...)]``) read from the app's state, which
the lifespan in :mod:`server.api.app` fills; nothing here holds state of its own.  They are
async: each is a lookup or a constant-time comparison, no reason to queue for the thread pool.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request
from prometheus_client import CollectorRegistry

from server.api.render_cache import RouteCaches
from server.auth import token_matches
from server.console.session import console_write_allowed
from server.service.service import Service


async def get_service(request: Request) -> Service:
    """The running service (created by the lifespan); async, so it costs no thread-pool hop."""
    svc: Service = request.app.state.svc
    return svc


# With postponed annotations FastAPI resolves a route's dependencies by name in the globals of the
# route's module, so each route module imports these aliases (not only for the type checker).
Svc = Annotated[Service, Depends(get_service)]


def actor_of(svc: Service, request: Request) -> str | None:
    """Who a request writes as: ``api`` (bearer token) or ``console`` (the console page's session
    cookie and header); None without either."""
    if token_matches(svc.token, request.headers.get("authorization")):
        return "api"
    if console_write_allowed(svc.token, request):
        return "console"
    return None


async def writer(request: Request) -> str:
    """Admit a write, and say whose it is for the audit log (see :func:`actor_of`); 401 otherwise."""
    actor = actor_of(request.app.state.svc, request)
    if actor is None:
        raise HTTPException(
            401,
            "authorization: a valid 'Bearer <token>' header is required to change anything",
            headers={"WWW-Authenticate": "Bearer"},
        )
    return actor


Actor = Annotated[str, Depends(writer)]
"""Depending on it admits only writers (401 otherwise); its value is who wrote, for the audit log."""


async def stopper(request: Request) -> str:
    """Admit anyone to stop the machine, and say who for the audit log: ``api`` or ``console`` as
    :func:`writer` would, else ``anonymous`` with where the request came from (peer address,
    Origin, User-Agent).  Stopping is never the dangerous direction: whoever can see the machine
    must be able to stop it, token or not, as with a mushroom button on the cabinet."""
    actor = actor_of(request.app.state.svc, request)
    if actor is not None:
        return actor
    peer = f"{request.client.host}:{request.client.port}" if request.client else "unknown peer"
    origin = request.headers.get("origin", "no origin")
    agent = request.headers.get("user-agent", "no user-agent")[:120]
    return f"anonymous ({peer}; {origin}; {agent})"


Stopper = Annotated[str, Depends(stopper)]
"""Depending on it admits everyone; its value is who stopped, and from where."""


async def get_metrics_registry(request: Request) -> CollectorRegistry:
    """The app's Prometheus registry (created by the lifespan), read at each scrape of ``/metrics``."""
    registry: CollectorRegistry = request.app.state.metrics
    return registry


MetricsRegistry = Annotated[CollectorRegistry, Depends(get_metrics_registry)]


async def get_render_caches(request: Request) -> RouteCaches:
    """The app's render caches (created by the lifespan; see :mod:`server.api.render_cache`)."""
    caches: RouteCaches = request.app.state.render_caches
    return caches


Caches = Annotated[RouteCaches, Depends(get_render_caches)]


# ---- the console's hooks (its own routes take them as plain functions) ------------------------
