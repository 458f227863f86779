"""Telemetry: the last seconds of trace rows (REST), and a stream of samples (WebSocket).

The WebSocket ``/api/telemetry/ws`` sends one sample (:func:`server.api.rows.sample`) at the
subscribed rate; a client changes its subscription (rate, fields) by sending a
:class:`~server.api.schemas.TelemetrySubscribe` as JSON, answered ``{"subscribed": ...}`` or
``{"error": ...}``.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Annotated, Any

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from server.api.deps import Svc
from server.api.rows import sample
from server.api.schemas import TelemetrySubscribe
from server.machine.trace import TRACE_COLUMNS
from server.service.requests import describe_errors
from server.service.service import Service

router = APIRouter()


@router.get("/api/telemetry")
def get_telemetry(
    svc: Svc,
    seconds: Annotated[float, Query(gt=0, le=10, allow_inf_nan=False)] = 1.0,
    every: Annotated[int, Query(ge=1, le=1000)] = 10,
) -> dict[str, Any]:
    rows = svc.loop.ring.latest(int(seconds / svc.dt_s))[::every]
    cols = {name: rows[:, i].tolist() for i, name in enumerate(TRACE_COLUMNS) if name not in ("state",)}
    return {"columns": list(cols), "n": len(rows), "data": cols}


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
