"""Telemetry: the last seconds of trace rows (REST), and a stream of samples (WebSocket).

``GET /api/telemetry`` is bounded by its window (``seconds`` ≤ 10, so at most 10,000 rows before
``every`` decimates them); ``since_tick`` is its cursor: only rows of a later tick, so a poller
that passes the last tick it got (with ``every=1``) sees each row once, with no gap while the
window still holds the rows since.  Its data change every period, so it is not cached; its body
is rendered in the worker thread (one ``tolist`` of the window, pydantic's serialiser), not
validated and rendered again by FastAPI on the event loop.

The WebSocket ``/api/telemetry/ws`` sends one sample (:func:`server.api.rows.sample`) at the
subscribed rate; a client changes its subscription (rate, fields) by sending a
:class:`~server.api.schemas.TelemetrySubscribe` as JSON, answered ``{"subscribed": ...}`` or
``{"error": ...}``.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Annotated, Any

from fastapi import APIRouter, Query, Response, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from server.api.deps import Svc
from server.api.render_cache import json_bytes, json_response
from server.api.rows import sample
from server.api.schemas import MAX_ID, TelemetrySubscribe
from server.machine.trace import COL, TRACE_COLUMNS
from server.service.requests import describe_errors
from server.service.service import Service

router = APIRouter()


SHOWN_COLUMNS = tuple((i, name) for i, name in enumerate(TRACE_COLUMNS) if name != "state")
"""The trace columns ``/api/telemetry`` sends (index in a row, name): all but the state code."""


@router.get("/api/telemetry", response_model=dict[str, Any])
def get_telemetry(
    svc: Svc,
    seconds: Annotated[float, Query(gt=0, le=10, allow_inf_nan=False)] = 1.0,
    every: Annotated[int, Query(ge=1, le=1000)] = 10,
    since_tick: Annotated[int | None, Query(ge=0, le=MAX_ID)] = None,
) -> Response:
    rows = svc.loop.ring.latest(int(seconds / svc.dt_s))
    if since_tick is not None:
        rows = rows[rows[:, COL["tick"]] > since_tick]
    rows = rows[::every]
    by_column = rows.T.tolist()  # one conversion for the whole window (empty lists if no rows)
    cols = {name: by_column[i] for i, name in SHOWN_COLUMNS}
    return json_response(json_bytes({"columns": list(cols), "n": len(rows), "data": cols}))


@router.websocket("/api/telemetry/ws")
async def telemetry_ws(ws: WebSocket) -> None:
    svc: Service = ws.app.state.svc
    await ws.accept()
    subscription = _Subscription()
    reader = asyncio.create_task(subscription.follow(ws))
    clock = asyncio.get_running_loop().time
    try:
        due = clock()
        while not reader.done():
            rows = svc.loop.ring.latest(1)
            if len(rows):
                await ws.send_json(sample(rows[-1], subscription.current.fields))
            # An absolute schedule: sleeping a whole interval after each send ran the stream
            # slow by the send's own time (47.7 Hz of 50).  A client that falls more than an
            # interval behind restarts the schedule rather than getting a burst.
            interval_s = 1.0 / subscription.current.rate_hz
            due += interval_s
            now = clock()
            if due < now - interval_s:
                due = now
            await asyncio.sleep(max(0.0, due - now))
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        reader.cancel()
        with contextlib.suppress(BaseException):
            await reader


class _Subscription:
    """One client's current subscription, replaced by each valid one it sends."""

    def __init__(self) -> None:
        self.current = TelemetrySubscribe()

    async def follow(self, ws: WebSocket) -> None:
        """Read the client's messages until it goes (the disconnect ends the stream too)."""
        while True:
            text = await ws.receive_text()
            try:
                self.current = TelemetrySubscribe.model_validate_json(text)
                await ws.send_json({"subscribed": self.current.model_dump()})
            except ValidationError as exc:
                await ws.send_json({"error": describe_errors(exc.errors(), whole="message")})
