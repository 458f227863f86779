"""The FastAPI service: REST for moves, gains and state; a telemetry WebSocket; runs and audit.

``create_app(config_path)`` builds an app whose lifespan owns everything: the storage, the loop
process, the recorder.  Nothing is created at import time.  Every write endpoint needs the
bearer token and goes to the audit log; every input is validated here, at the edge, and a bad
one changes nothing (the loop validates again before it applies anything).  The routes are in
:mod:`server.api.routes` (one module per resource); this module only assembles them.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import anyio.to_thread
from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from arcsync_core.errors import ArcsyncError
from server.api import handlers
from server.api.body_limit import BodyLimit
from server.api.prometheus import metrics_registry
from server.api.query_tokens import RefuseQueryTokens, install_log_redaction
from server.api.refusals import http_status
from server.api.render_cache import RouteCaches
from server.api.routes import ROUTERS, faults
from server.api.routes.pages import DOCS_ASSETS, WEB_ASSETS
from server.api.schemas import ERRORS
from server.api.security_headers import SecurityHeaders
from server.api.state_process import PublicAddress, StateServerProcess, adopt_or_start, state_server_spec
from server.config import load_config
from server.console import proxy, session
from server.console.console import Console
from server.service.errors import ServiceError
from server.service.service import Service

API_THREADS = 2
"""Threads for the API's sync endpoints: two held GET /api/state p99 under 200 req/s at 5.8 ms where four
gave 20 ms (fewer threads taking turns at the GIL), and the heavy endpoints got faster too."""

GIL_SWITCH_INTERVAL_S = 0.0005
"""The API process's thread switch interval [s] (Python's default is 0.005)."""


def create_app(config_path: Path | str, estop_port: int | None = None, public: PublicAddress | None = None) -> FastAPI:
    """The service for one config file; start it with uvicorn (``arcsync serve``).  ``estop_port``:
    where the e-stop listener binds (0: any free port; None: ``server.estop.port``).  ``public``:
    the state server (:mod:`server.api.state_server`) listens there and passes all but
    ``GET /api/state`` to uvicorn on ``public.backend_path``; None: uvicorn serves everything."""
    path = Path(config_path).resolve()
    cfg = load_config(path)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Python hands the GIL between threads every 5 ms by default: a thread-pool request busy
        # serialising JSON then holds the event loop (and every cheap request behind it) that
        # long. A shorter interval trades a little throughput for the latency tail.
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        # Sync endpoints run in anyio's thread pool (40 threads by default). Under load that many
        # threads mostly take turns at the GIL, and each turn delays the event loop's own
        # requests; a few threads serve the same rate with a shorter latency tail.
        anyio.to_thread.current_default_thread_limiter().total_tokens = API_THREADS
        svc = Service(path, http_status, estop_port)
        app.state.svc = svc
        app.state.metrics = metrics_registry(svc)
        app.state.render_caches = RouteCaches()
        app.state.console = None
        state_server: StateServerProcess | None = None
        try:
            if public is not None:
                # ``serve`` started it beside the loop (server.api.state_process): adopted here.
                spec = state_server_spec(public, svc.cfg, svc.data_dir, svc.loop.blocks, os.getpid())
                state_server = adopt_or_start(spec)
            if svc.cfg.server.console.enabled:
                app.state.console = Console(svc, svc.cfg.server.console)
                app.state.console.start()
            yield
        finally:
            if state_server is not None:
                state_server.stop()
            if app.state.console is not None:
                app.state.console.stop()
            svc.close()

    # The docs page is our own (server.api.routes.pages): FastAPI's loads Swagger UI from a CDN,
    # and the machine this runs beside may have no internet.
    app = FastAPI(
        title="arcsync",
        version="0.1.0",
        lifespan=lifespan,
        responses=ERRORS,
        description="Synchronised three-axis motion under adaptive robust control.",
        docs_url=None,
        redoc_url=None,
    )

    # Innermost first: a token in a query is refused before anything reads the request.
    app.add_middleware(RefuseQueryTokens)
    app.add_middleware(BodyLimit, max_bytes=cfg.server.limits.max_body_bytes)
    app.add_middleware(SecurityHeaders)
    install_log_redaction()

    app.exception_handler(RequestValidationError)(handlers.validation_error)
    app.exception_handler(StarletteHTTPException)(handlers.http_error)
    app.exception_handler(ServiceError)(handlers.service_error)
    app.exception_handler(ArcsyncError)(handlers.arcsync_error)

    # The console's own routes first (the session cookie, the viser relay), then ours.
    app.include_router(session.router)
    app.include_router(proxy.router)
    for router in ROUTERS:
        app.include_router(router)
    if cfg.sim.fault_endpoint:
        app.include_router(faults.router)
    app.mount("/assets", StaticFiles(directory=WEB_ASSETS), name="assets")
    app.mount("/docs-assets", StaticFiles(directory=DOCS_ASSETS), name="docs-assets")
    return app
