"""The ``GET /api/state`` document, from the loop's shared memory only.

One function for both places that serve it: the API's own route and the state server
(:mod:`server.api.state_server`), a process of its own that answers ``/api/state`` on the same
port without waiting behind the API's other requests.  Both render it with
:func:`render_json`, so the bytes are the same.

Light on purpose (numpy, the trace's layout and pydantic's JSON serialiser, no FastAPI, no
pydantic models, no config): the state server imports it, and it starts beside the loop at
``serve``'s start, where each import is time before the first answer.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pydantic_core

from server.machine.trace import COL, STATES_BY_CODE, row_vector

if TYPE_CHECKING:
    from server.service.loop_view import LoopView


def vec(row: np.ndarray, name: str) -> list[float]:
    """One per-axis field of ``row`` (``measured_mm``, ...) as three floats."""
    return [float(x) for x in row_vector(row, name)]


def render_json(content: Any) -> bytes:
    """``content`` as JSON bytes, as FastAPI renders a ``dict[str, Any]`` return: pydantic's
    serialiser (compact, non-finite floats as ``null``), which
    :func:`server.api.render_cache.json_bytes` calls through a ``TypeAdapter(Any)``."""
    return pydantic_core.to_json(content, inf_nan_mode="null")


def state_document(view: LoopView) -> dict[str, Any]:
    """The machine's state, its last trace row's figures, the loop's figures and the disk's.

    Raises :class:`~server.service.errors.ServiceError` (unavailable) before the loop has written
    a row or published its status.
    """
    row = view.latest()
    status = view.machine_status()
    stalled = view.loop_stalled()
    if stalled is not None:
        # The last row says what the loop last did, not what it does now: nobody is in control.
        status = {**status, "fault": stalled}
    return {
        "state": STATES_BY_CODE[int(row[COL["state"]])].value if stalled is None else "fault",
        "braking": bool(status.get("braking")),
        "tick": int(row[COL["tick"]]),
        "t_s": float(row[COL["t_s"]]),
        "positions_mm": vec(row, "measured_mm"),
        "desired_mm": vec(row, "desired_mm"),
        "velocity_mm_s": vec(row, "velocity_mm_s"),
        "tracking_error_mm": vec(row, "tracking_error_mm"),
        "sync_error_mm": vec(row, "sync_error_mm"),
        "command_v": vec(row, "command_v"),
        "controller": status["controller"],
        "hal": view.hal_kind,
        "fault": status["fault"],
        "queue": status["queue"],
        "queue_length": status.get("queue_length", len(status["queue"])),
        "running_move": status["running"],
        "peak_following_error_mm": status["peak_following_error_mm"],
        "loop": view.loop_stats(),
        **({"bus": view.bus_stats(status)} if view.hal_kind == "canopen" else {}),
        "storage": view.storage_status(),
    }
