"""The FastAPI service: REST for moves, gains and state; a telemetry WebSocket; runs and audit.

``create_app(config_path)`` builds an app whose lifespan owns everything: the storage, the loop
process, the recorder.  Nothing is created at import time.  Every write endpoint needs the
bearer token and goes to the audit log; every input is validated here, at the edge, and a bad
one changes nothing (the loop validates again before it applies anything).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import sys
from collections.abc import AsyncIterator, Iterator, Sequence
from pathlib import Path
from typing import Annotated, Any

import anyio.to_thread
import fastapi_offline
import numpy as np
from fastapi import Depends, FastAPI, HTTPException, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import HTTPConnection
from starlette.types import ASGIApp, Receive, Scope, Send

from arcsync_core.errors import ArcsyncError
from server.api.refusals import http_status, status_of
from server.api.schemas import (
    ERRORS,
    MAX_ID,
    TELEMETRY_FIELDS,
    ControllerName,
    ControllerPut,
    ExperimentCreate,
    FaultInject,
    GainsPatch,
    Id,
    IdentifyRequest,
    JogCommand,
    MoveCreate,
    TelemetrySubscribe,
    describe_errors,
)
from server.api.security_headers import SecurityHeaders
from server.auth import token_matches
from server.config import load_config
from server.console.console import Console
from server.console.door import ViserUpstream
from server.console.proxy import add_proxy_routes
from server.console.session import add_session_routes, console_write_allowed
from server.loop.process import (
    COMPUTE_BIN_US,
    COMPUTE_BINS,
    HIST_BIN_US,
    HIST_BINS,
    S_BHIST,
    S_CHIST,
    S_CYCLES,
    S_HIST,
    S_LATE,
)
from server.machine.trace import COL, TRACE_COLUMNS, row_vector
from server.service.errors import ServiceError
from server.service.recorder import state_of
from server.service.service import Service


async def get_service(request: Request) -> Service:
    """The running service (created by the lifespan); async, so it costs no thread-pool hop."""
    svc: Service = request.app.state.svc
    return svc


# Module level, not inside create_app: with postponed annotations FastAPI resolves the
# dependency by name in the module's globals.
Svc = Annotated[Service, Depends(get_service)]


# async: a constant-time comparison, no reason to queue for the thread pool.
async def writer(request: Request) -> str:
    """Admit a write, and say whose it is for the audit log: ``api`` (bearer token) or
    ``console`` (the console page's session cookie and header)."""
    svc: Service = request.app.state.svc
    if token_matches(svc.token, request.headers.get("authorization")):
        return "api"
    if console_write_allowed(svc.token, request):
        return "console"
    raise HTTPException(
        401,
        "authorization: a valid 'Bearer <token>' header is required to change anything",
        headers={"WWW-Authenticate": "Bearer"},
    )


Actor = Annotated[str, Depends(writer)]
"""Depending on it admits only writers (401 otherwise); its value is who wrote, for the audit log."""


async def stopper(request: Request) -> str:
    """Admit anyone to stop the machine, and say who for the audit log: ``api`` or ``console`` as
    :func:`writer` would, else ``anonymous`` with where the request came from (peer address,
    Origin, User-Agent).  Stopping is never the dangerous direction: whoever can see the machine
    must be able to stop it, token or not, as with a mushroom button on the cabinet."""
    svc: Service = request.app.state.svc
    if token_matches(svc.token, request.headers.get("authorization")):
        return "api"
    if console_write_allowed(svc.token, request):
        return "console"
    peer = f"{request.client.host}:{request.client.port}" if request.client else "unknown peer"
    origin = request.headers.get("origin", "no origin")
    agent = request.headers.get("user-agent", "no user-agent")[:120]
    return f"anonymous ({peer}; {origin}; {agent})"


Stopper = Annotated[str, Depends(stopper)]
"""Depending on it admits everyone; its value is who stopped, and from where."""


def _vec(row: np.ndarray, name: str) -> list[float]:
    return [float(x) for x in row_vector(row, name)]


def _estimates(row: np.ndarray) -> list[list[float]] | None:
    values = row[COL["estimate_0_theta1"] : COL["estimate_0_theta1"] + 9]
    if np.all(np.isnan(values)):
        return None
    return values.reshape(3, 3).tolist()


WEB_ASSETS = Path(__file__).resolve().parents[2] / "web_assets"
"""The landing page and its script and style (served at ``/`` and ``/assets/``)."""

API_THREADS = 2
"""Threads for the API's sync endpoints: two held GET /api/state p99 under 200 req/s at 5.8 ms where four
gave 20 ms (fewer threads taking turns at the GIL), and the heavy endpoints got faster too."""

GIL_SWITCH_INTERVAL_S = 0.0005
"""The API process's thread switch interval [s] (Python's default is 0.005)."""


class BodyLimit:
    """Refuse a request whose declared body is above ``max_bytes`` (413) before it is read.

    Under ``arcsync serve`` the HTTP protocol has refused it already (server.api.edge, which also
    bounds chunked bodies); this keeps the app bounded under any other ASGI server or test client.
    A plain ASGI middleware: Starlette's ``@app.middleware("http")`` wraps every request in a
    task and streams, which cost about a millisecond per request here.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            for name, value in scope["headers"]:
                if name == b"content-length":
                    length = value.decode("latin-1")
                    if not length.isdigit() or int(length) > self.max_bytes:
                        response = JSONResponse(
                            {"detail": f"body: {length} bytes is above the limit of {self.max_bytes} bytes"}, 413
                        )
                        await response(scope, receive, send)
                        return
        await self.app(scope, receive, send)


def create_app(config_path: Path | str, estop_port: int | None = None) -> FastAPI:
    """The service for one config file; start it with uvicorn (``arcsync serve``).  ``estop_port``:
    where the e-stop listener binds (0: any free port; None: ``server.estop.port``)."""
    path = Path(config_path).resolve()
    max_body_bytes = load_config(path).server.limits.max_body_bytes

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
        app.state.console = None
        try:
            if svc.cfg.server.console.enabled:
                app.state.console = Console(svc, svc.cfg.server.console)
                app.state.console.start()
            yield
        finally:
            if app.state.console is not None:
                app.state.console.stop()
            svc.close()

    # The docs page is our own (below): FastAPI's loads Swagger UI from a CDN, and the machine
    # this runs beside may have no internet.
    app = FastAPI(
        title="arcsync",
        version="0.1.0",
        lifespan=lifespan,
        responses=ERRORS,
        description="Synchronised three-axis motion under adaptive robust control.",
        docs_url=None,
        redoc_url=None,
    )

    app.add_middleware(BodyLimit, max_bytes=max_body_bytes)
    app.add_middleware(SecurityHeaders)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        detail = describe_errors(exc.errors())
        if request.method in WRITE_METHODS:
            await run_in_threadpool(_audit_edge_refusal, request, 422, detail, exc.body)
        return JSONResponse(
            {
                "detail": detail,
                "errors": json.loads(
                    json.dumps([{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()])
                ),
            },
            422,
        )

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        # A write refused at the door (401) is audited, aggregated and without its body (see
        # server.audit); other HTTP errors of writes (a route's own 4xx) are audited whole.
        if request.method in WRITE_METHODS and exc.status_code >= 400:
            if exc.status_code == 401:
                _audit_edge_refusal(request, 401, str(exc.detail), None)  # counted; written once per window
            else:
                await run_in_threadpool(_audit_edge_refusal, request, exc.status_code, str(exc.detail), None)
        return await http_exception_handler(request, exc)

    @app.exception_handler(ServiceError)
    async def service_error(request: Request, exc: ServiceError) -> JSONResponse:
        return JSONResponse({"detail": exc.detail}, http_status(exc.reason))

    @app.exception_handler(ArcsyncError)
    async def arcsync_error(request: Request, exc: ArcsyncError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_of(exc))

    # ---- the console: landing page, session, the viser relay -------------------------
    def token_of(conn: HTTPConnection) -> str:
        svc: Service = conn.app.state.svc
        return svc.token

    def viser_upstream_of(conn: HTTPConnection) -> ViserUpstream | None:
        console: Console | None = conn.app.state.console
        return None if console is None else console.upstream

    add_session_routes(app, token_of)
    add_proxy_routes(app, token_of, viser_upstream_of)

    @app.get("/", include_in_schema=False)
    def landing() -> FileResponse:
        return FileResponse(WEB_ASSETS / "index.html", headers={"cache-control": "no-store"})

    app.mount("/assets", StaticFiles(directory=WEB_ASSETS), name="assets")

    @app.get("/docs", include_in_schema=False)
    def docs() -> FileResponse:
        return FileResponse(WEB_ASSETS / "docs.html", headers={"cache-control": "no-store"})

    # Swagger UI 5 (it reads OpenAPI 3.1, which FastAPI writes) as fastapi-offline ships it; only
    # its files are used: its page starts Swagger from an inline script, which our CSP forbids.
    app.mount(
        "/docs-assets", StaticFiles(directory=Path(fastapi_offline.__file__).parent / "static"), name="docs-assets"
    )

    # ---- health, state ----------------------------------------------------------------
    @app.get("/healthz", responses={503: {"description": "the loop is not running or its heartbeat is late"}})
    def healthz(svc: Svc) -> JSONResponse:
        alive = svc.loop.process.is_alive()
        stalled = svc.loop_stalled()
        # storage.low_disk refuses moves but is not the loop's health: it does not make this 503.
        body = {
            "ok": stalled is None,
            "loop_alive": alive,
            "storage": svc.storage_status(),
            "estop_port": None if svc.estop_port is None else svc.estop_port.port,
            **({"fault": stalled} if stalled is not None else {}),
        }
        return JSONResponse(body, status_code=200 if stalled is None else 503)

    # async: it reads shared memory only (no loop round trip, no database), so it runs on the
    # event loop and skips the thread-pool hop the other endpoints pay.
    @app.get("/api/state")
    async def get_state(svc: Svc) -> dict[str, Any]:
        row = svc.latest()
        status = svc.machine_status()
        stalled = svc.loop_stalled()
        if stalled is not None:
            # The last row says what the loop last did, not what it does now: nobody is in control.
            status = {**status, "fault": stalled}
        return {
            "state": state_of(row) if stalled is None else "fault",
            "braking": bool(status.get("braking")),
            "tick": int(row[COL["tick"]]),
            "t_s": float(row[COL["t_s"]]),
            "positions_mm": _vec(row, "measured_mm"),
            "desired_mm": _vec(row, "desired_mm"),
            "velocity_mm_s": _vec(row, "velocity_mm_s"),
            "tracking_error_mm": _vec(row, "tracking_error_mm"),
            "sync_error_mm": _vec(row, "sync_error_mm"),
            "command_v": _vec(row, "command_v"),
            "controller": status["controller"],
            "hal": svc.cfg.hal.kind,
            "fault": status["fault"],
            "queue": status["queue"],
            "queue_length": status.get("queue_length", len(status["queue"])),
            "running_move": status["running"],
            "peak_following_error_mm": status["peak_following_error_mm"],
            "loop": svc.loop_stats(),
            **({"bus": svc.bus_stats(status)} if svc.cfg.hal.kind == "canopen" else {}),
            "storage": svc.storage_status(),
        }

    # ---- machine commands -------------------------------------------------------------
    def command(name: str, op: str) -> None:
        def endpoint(svc: Svc, actor: Actor) -> dict[str, Any]:
            return svc.command(op, actor=actor)

        endpoint.__name__ = f"post_{op}"
        app.post(f"/api/{name}", summary=f"{name} the machine")(endpoint)

    for name in ("enable", "disable", "reset"):
        command(name, name)

    @app.post("/api/stop", summary="stop the machine under control (no token needed)")
    def post_stop(svc: Svc, actor: Stopper) -> dict[str, Any]:
        return svc.command("stop", actor=actor)

    # E-stop does not queue behind other requests for the thread pool: it runs on the event loop
    # at once. It blocks it for the loop round trip and the audit write (a few ms), which is the
    # right trade for the one command that must never wait.  No token: anyone may stop.
    @app.post("/api/estop", summary="estop the machine (no token needed)")
    async def post_estop(svc: Svc, actor: Stopper) -> dict[str, Any]:
        return svc.command("estop", actor=actor)

    @app.post("/api/jog", summary="jog all axes together while renewed (dead-man)")
    def post_jog(body: JogCommand, svc: Svc, actor: Actor) -> dict[str, Any]:
        return svc.jog(body, actor=actor)

    @app.post("/api/following-error/reset")
    def reset_peak(svc: Svc, actor: Actor) -> dict[str, Any]:
        return svc.reset_peak_following_error(actor)

    # ---- moves ------------------------------------------------------------------------
    @app.post("/api/moves", status_code=202)
    def post_move(body: MoveCreate, svc: Svc, actor: Actor) -> dict[str, Any]:
        return svc.queue_move(body, actor=actor)

    @app.get("/api/moves")
    def list_moves(svc: Svc, limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[dict[str, Any]]:
        return svc.moves.recent(limit)

    @app.get("/api/moves/{move_id}")
    def get_move(move_id: Id, svc: Svc) -> dict[str, Any]:
        move = svc.moves.get(move_id)
        if move is None:
            raise HTTPException(404, f"moves/{move_id}: no such move")
        return move

    @app.delete("/api/moves/{move_id}")
    def cancel_move(move_id: Id, svc: Svc, actor: Actor) -> dict[str, Any]:
        return svc.cancel_move(move_id, actor=actor)

    # ---- gains, controller, estimates -------------------------------------------------
    @app.get("/api/gains")
    def get_gains(svc: Svc, controller: ControllerName | None = None) -> dict[str, Any]:
        return svc.gains(controller)

    @app.patch("/api/gains")
    def patch_gains(body: GainsPatch, svc: Svc, actor: Actor) -> dict[str, Any]:
        return svc.patch_gains(body, actor=actor)

    @app.put("/api/controller")
    def put_controller(body: ControllerPut, svc: Svc, actor: Actor) -> dict[str, Any]:
        return svc.set_controller(body.controller, actor=actor)

    @app.get("/api/estimates")
    def get_estimates(svc: Svc) -> dict[str, Any]:
        row = svc.latest()
        gains = svc.call("gains", kind=None)
        est = _estimates(row)
        out: dict[str, Any] = {
            "controller": gains["controller"],
            "parameters": ["theta1", "theta2", "d"],
            "estimates": est,
        }
        if "theta_min" in gains["gains"]:
            out["theta_min"] = gains["gains"]["theta_min"]
            out["theta_max"] = gains["gains"]["theta_max"]
        return out

    # ---- telemetry --------------------------------------------------------------------
    @app.get("/api/telemetry")
    def get_telemetry(
        svc: Svc,
        seconds: Annotated[float, Query(gt=0, le=10, allow_inf_nan=False)] = 1.0,
        every: Annotated[int, Query(ge=1, le=1000)] = 10,
    ) -> dict[str, Any]:
        rows = svc.loop.ring.latest(int(seconds / svc.dt_s))[::every]
        cols = {name: rows[:, i].tolist() for i, name in enumerate(TRACE_COLUMNS) if name not in ("state",)}
        return {"columns": list(cols), "n": len(rows), "data": cols}

    @app.websocket("/api/telemetry/ws")
    async def telemetry_ws(ws: WebSocket) -> None:
        svc: Service = ws.app.state.svc
        await ws.accept()
        sub = TelemetrySubscribe()

        async def receive() -> None:
            nonlocal sub
            while True:
                text = await ws.receive_text()
                try:
                    sub = TelemetrySubscribe.model_validate_json(text)
                    await ws.send_json({"subscribed": sub.model_dump()})
                except ValidationError as exc:
                    await ws.send_json({"error": describe_errors(exc.errors(), whole="message")})

        reader = asyncio.create_task(receive())
        clock = asyncio.get_running_loop().time
        try:
            due = clock()
            while not reader.done():
                rows = svc.loop.ring.latest(1)
                if len(rows):
                    await ws.send_json(_sample(rows[-1], sub.fields))
                # An absolute schedule: sleeping a whole interval after each send ran the stream
                # slow by the send's own time (47.7 Hz of 50).  A client that falls more than an
                # interval behind restarts the schedule rather than getting a burst.
                due += 1.0 / sub.rate_hz
                now = clock()
                if due < now - 1.0 / sub.rate_hz:
                    due = now
                await asyncio.sleep(max(0.0, due - now))
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            reader.cancel()
            with contextlib.suppress(BaseException):
                await reader

    # ---- runs and events --------------------------------------------------------------
    @app.get("/api/runs")
    def list_runs(
        svc: Svc,
        limit: Annotated[int, Query(ge=1, le=1000)] = 50,
        offset: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
        kind: Annotated[str | None, Query(max_length=32)] = None,
    ) -> list[dict[str, Any]]:
        return svc.storage.list_runs(limit=limit, offset=offset, kind=kind)

    @app.get("/api/runs/{run_id}")
    def get_run(run_id: Id, svc: Svc) -> dict[str, Any]:
        return svc.storage.get_run(run_id)

    @app.get("/api/runs/{run_id}/trace.csv")
    def get_trace_csv(run_id: Id, svc: Svc) -> StreamingResponse:
        svc.storage.get_run(run_id)
        lines: Iterator[str] = svc.storage.trace_csv(run_id)
        return StreamingResponse(
            lines, media_type="text/csv", headers={"Content-Disposition": f'attachment; filename="run-{run_id}.csv"'}
        )

    @app.get("/api/events")
    def list_events(
        svc: Svc,
        since_id: Annotated[int, Query(ge=0, le=MAX_ID)] = 0,
        limit: Annotated[int, Query(ge=1, le=10000)] = 200,
        kind: Annotated[str | None, Query(max_length=32)] = None,
    ) -> list[dict[str, Any]]:
        return svc.storage.list_events(since_id=since_id, limit=limit, kind=kind)

    # ---- experiments ------------------------------------------------------------------
    @app.post("/api/experiments", status_code=202)
    def post_experiment(body: ExperimentCreate, svc: Svc, actor: Actor) -> dict[str, Any]:
        return svc.start_experiment(body, actor)

    @app.get("/api/experiments/{exp_id}")
    def get_experiment(exp_id: Id, svc: Svc) -> dict[str, Any]:
        exp = svc.experiments.get(exp_id)
        if exp is None:
            raise HTTPException(404, f"experiments/{exp_id}: no such experiment")
        return exp.public()

    # ---- identification ---------------------------------------------------------------
    @app.post("/api/identify", summary="identify θ1, θ2 and friction per axis on the live machine")
    async def post_identify(body: IdentifyRequest, svc: Svc, actor: Actor, wait: bool = True) -> JSONResponse:
        """Run the excitation and answer with the fit (``wait=false``: answer 202 at once and
        follow ``GET /api/identify/{id}``).  Waiting costs no worker thread: the session runs on
        its own, this only polls it."""
        session = await run_in_threadpool(svc.identify.start, body, actor)
        if not wait:
            return JSONResponse(session.public(), 202)
        while not session.done.is_set():
            await asyncio.sleep(0.1)
        public = session.public()
        if session.state == "aborted":
            return JSONResponse({"detail": session.message, "identification": public}, 409)
        if session.state == "failed":
            return JSONResponse({"detail": session.message, "identification": public}, 422)
        return JSONResponse(public, 200)

    @app.get("/api/identify/{session_id}")
    def get_identify(session_id: Id, svc: Svc) -> dict[str, Any]:
        return svc.identify.get(session_id).public()

    @app.post("/api/identify/{run_id}/apply", summary="apply an identification's nominal values and boxes")
    def apply_identify(run_id: Id, svc: Svc, actor: Actor) -> dict[str, Any]:
        return svc.identify.apply(run_id, actor)

    # ---- Prometheus -------------------------------------------------------------------
    @app.get("/metrics", response_class=PlainTextResponse)
    async def metrics(svc: Svc) -> str:  # shared memory only, like /api/state
        st = svc.loop.status.values
        stats = svc.loop_stats()
        lines = [
            "# HELP arcsync_loop_cycles_total Control periods run.",
            "# TYPE arcsync_loop_cycles_total counter",
            f"arcsync_loop_cycles_total {int(st[S_CYCLES])}",
            "# HELP arcsync_loop_late_periods_total Periods longer than 1.5 sample periods.",
            "# TYPE arcsync_loop_late_periods_total counter",
            f"arcsync_loop_late_periods_total {int(st[S_LATE])}",
            "# HELP arcsync_loop_p99_period_seconds p99 period over the last 5 s.",
            "# TYPE arcsync_loop_p99_period_seconds gauge",
            f"arcsync_loop_p99_period_seconds {stats['p99_period_us'] / 1e6:.9f}",
        ]
        for name, help_text, base, bins, bin_us in (
            ("arcsync_loop_period_seconds", "Loop period histogram.", S_HIST, HIST_BINS, HIST_BIN_US),
            (
                "arcsync_loop_compute_seconds",
                "Controller compute per cycle: velocity estimate and controller step.",
                S_CHIST,
                COMPUTE_BINS,
                COMPUTE_BIN_US,
            ),
            (
                "arcsync_loop_busy_seconds",
                "Loop work per cycle apart from the time inside the HAL.",
                S_BHIST,
                COMPUTE_BINS,
                COMPUTE_BIN_US,
            ),
        ):
            lines += [f"# HELP {name} {help_text}", f"# TYPE {name} histogram"]
            total = 0
            for b in range(bins):
                total += int(st[base + b])
                le = "+Inf" if b == bins - 1 else f"{(b + 1) * bin_us / 1e6:.6f}"
                lines.append(f'{name}_bucket{{le="{le}"}} {total}')
            lines.append(f"{name}_count {total}")
        row = svc.loop.ring.latest(1)
        if len(row):
            lines += ["# HELP arcsync_state Machine state (1 for the current one).", "# TYPE arcsync_state gauge"]
            current = state_of(row[-1])
            lines += [
                f'arcsync_state{{state="{s}"}} {int(s == current)}'
                for s in ("disabled", "enabled", "moving", "fault", "estop")
            ]
        return "\n".join(lines) + "\n"

    # ---- sim fault injection (only when the config enables it) -------------------------
    cfg = load_config(path)
    if cfg.sim.fault_endpoint:

        @app.post("/api/sim/faults")
        def inject_fault(body: FaultInject, svc: Svc, actor: Actor) -> dict[str, Any]:
            return svc.inject_fault(body, actor)

    return app


WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
"""Methods whose refusals at the edge are audited."""


def _audit_edge_refusal(request: Request, status: int, detail: str, body: Any) -> None:
    """Audit a write refused before it reached the service: a body or parameter that failed
    validation (with the body, as sent), or a 401 (aggregated, without the body: it is anyone's).
    A refusal that cannot be written must not turn the answer into a 500."""
    svc: Service | None = getattr(request.app.state, "svc", None)
    if svc is None:
        return
    what = f"{request.method} {request.url.path}"
    with contextlib.suppress(Exception):
        actor = _actor_of(svc, request)
        if actor is None:
            client = request.client.host if request.client is not None else "unknown"
            svc.refusals.unauthorized(client, request.method, request.url.path, status)
        else:
            svc.refusals.refused(what, actor, detail, status, body)


def _actor_of(svc: Service, request: Request) -> str | None:
    """Who a request writes as (the same test as :func:`writer`), None without a valid token."""
    if token_matches(svc.token, request.headers.get("authorization")):
        return "api"
    if console_write_allowed(svc.token, request):
        return "console"
    return None


def _sample(row: np.ndarray, fields: Sequence[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {"tick": int(row[COL["tick"]]), "t_s": float(row[COL["t_s"]]), "state": state_of(row)}
    for name in fields or TELEMETRY_FIELDS:
        if name == "estimates":
            out[name] = _estimates(row)
        else:
            out[name] = [None if math.isnan(x) else x for x in _vec(row, name)]
    return out
