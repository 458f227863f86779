"""The ``GET /api/state`` document, from the loop's shared memory only.

One function for both places that serve it: the API's own route and the state server
(:mod:`server.api.state_server`), a process of its own that answers ``/api/state`` on the same
port without waiting behind the API's other requests.  Both render it with
:func:`server.api.render_cache.json_bytes`, so the bytes are the same.
"""

from __future__ import annotations

from typing import Any

from server.api.rows import vec
from server.machine.trace import COL
from server.service.loop_view import LoopView
from server.service.recorder import state_of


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
        "state": state_of(row) if stalled is None else "fault",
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
        "hal": view.cfg.hal.kind,
        "fault": status["fault"],
        "queue": status["queue"],
        "queue_length": status.get("queue_length", len(status["queue"])),
        "running_move": status["running"],
        "peak_following_error_mm": status["peak_following_error_mm"],
        "loop": view.loop_stats(),
        **({"bus": view.bus_stats(status)} if view.cfg.hal.kind == "canopen" else {}),
        "storage": view.storage_status(),
    }
