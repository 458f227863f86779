"""The API process's recorder: loop events and telemetry rows into SQLite, and moves advanced in the move book.

One thread, every ~100 ms: read the loop's events *first*, then the telemetry ring (the loop
writes a period's row before it sends that period's events, so every row an event refers to
is already in the ring), create runs for moves that started, route rows to their runs, then
finish runs and log the other events.  Each append is its own commit, so a kill -9 loses at
most one interval of trace.  It keeps the last 2 s of rows so that a trip records a trace.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.loop.client import LoopClient
from server.machine.trace import COL, N_COLUMNS, STATES_BY_CODE, TRACE_COLUMNS
from server.service.move_book import MoveBook
from server.service.storage import RunState, Storage, StorageError

FloatArray = NDArray[np.float64]
log = logging.getLogger("arcsync.recorder")

TRIP_PRE_S = 2.0
INTERVAL_S = 0.1
FINISHED_STATES: dict[str, RunState] = {"done": "done", "aborted": "aborted", "failed": "failed"}


class Recorder:
    """Drains the loop into storage, and advances the moves in the move book from the loop's events."""

    def __init__(self, loop: LoopClient, storage: Storage, moves: MoveBook, sample_period_s: float) -> None:
        self.loop = loop
        self.storage = storage
        self.moves = moves
        self.dt_s = sample_period_s
        self.lock = threading.Lock()
        self.fault: dict[str, Any] | None = None
        self.lost_rows = 0
        self._run_of_move: dict[int, int] = {}
        self._pending: dict[int, list[FloatArray]] = {}
        self._recent: deque[FloatArray] = deque(maxlen=max(1, int(TRIP_PRE_S / sample_period_s / 100) + 2))
        self._index = loop.ring.count
        self._stop = threading.Event()
        self._listeners: list[Any] = []
        self._row_listeners: list[Callable[[FloatArray], None]] = []
        self._thread = threading.Thread(target=self._run, name="arcsync-recorder", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        with contextlib.suppress(Exception):
            self.drain()

    def add_listener(self, callback: Any) -> None:
        """``callback(event)`` for every loop event (notifications to consoles)."""
        self._listeners.append(callback)

    def add_row_listener(self, callback: Callable[[FloatArray], None]) -> None:
        """``callback(rows)`` with every drain's new trace rows (k, N_COLUMNS), oldest first, before
        that drain's events go to the event listeners (the scope's triggers)."""
        self._row_listeners.append(callback)

    def _run(self) -> None:
        while not self._stop.wait(INTERVAL_S):
            try:
                self.drain()
            except Exception:  # keep recording whatever one bad batch did
                log.exception("recorder: a drain failed")

    def drain(self) -> None:
        events: list[dict[str, Any]] = []
        conn = self.loop.events
        with contextlib.suppress(EOFError, OSError):
            while conn.poll():
                events.extend(conn.recv())
        rows, self._index, lost = self.loop.ring.read_since(self._index)
        self.lost_rows += lost
        trace = rows[:, :N_COLUMNS]
        if len(trace):
            self._recent.append(trace)
        for event in events:
            if event["type"] == "move" and event["state"] == "running":
                self._start_run(event)
        self._route(trace)
        for row_callback in self._row_listeners:
            try:
                row_callback(trace)
            except Exception:  # a listener must not stop the recording
                log.exception("recorder: a row listener failed")
        for event in events:
            self._log_event(event)
            for callback in self._listeners:
                with contextlib.suppress(Exception):
                    callback(event)

    def _start_run(self, event: dict[str, Any]) -> None:
        move_id = int(event["id"])
        move = self.moves.advance(move_id, "running", started_tick=event["tick"])
        params = {
            k: v
            for k, v in move.items()
            if k
            in (
                "id",
                "targets_mm",
                "profile",
                "duration_s",
                "max_velocity_mm_s",
                "max_acceleration_mm_s2",
                "max_jerk_mm_s3",
                "controller",
            )
        }
        run_id = self.storage.create_run("move", {"move_id": move_id, **params}, TRACE_COLUMNS)
        self.moves.advance(move_id, "running", run_id=run_id)
        self._run_of_move[move_id] = run_id
        pending = self._pending.pop(move_id, [])
        for chunk in pending:
            self.storage.append_trace(run_id, chunk)

    def _route(self, trace: FloatArray) -> None:
        if not len(trace):
            return
        ids = trace[:, COL["move_id"]]
        for move_id in np.unique(ids[ids >= 0]).astype(int):
            chunk = trace[ids == move_id]
            run_id = self._run_of_move.get(int(move_id))
            if run_id is None:
                self._pending.setdefault(int(move_id), []).append(chunk)
            else:
                try:
                    self.storage.append_trace(run_id, chunk)
                except StorageError:
                    log.warning("recorder: run %s no longer accepts rows", run_id)

    def _log_event(self, event: dict[str, Any]) -> None:
        kind = event["type"]
        if kind == "move":
            move_id = int(event["id"])
            state = event["state"]
            ended_tick = event.get("tick") if state in FINISHED_STATES else None
            self.moves.advance(
                move_id, state, metrics=event.get("metrics"), reason=event.get("reason") or None, ended_tick=ended_tick
            )
            run_id = self._run_of_move.get(move_id)
            if state in FINISHED_STATES and run_id is not None:
                self.storage.finish_run(
                    run_id, FINISHED_STATES[state], _finite(event.get("metrics")), event.get("reason")
                )
                self._run_of_move.pop(move_id, None)
            if state in ("queued", "running"):
                return  # the move registry has them; the audit log records writes and outcomes
            self.storage.add_event("move", f"move {move_id} {state}", detail=_finite(event), run_id=run_id)
        elif kind == "state":
            self.storage.add_event("state", f"{event['from']} → {event['to']} ({event['reason']})", detail=event)
        elif kind == "trip":
            with self.lock:
                self.fault = {"code": event["code"], "message": event["message"], "axis": event["axis"]}
            run_id = self._record_trip(event)
            self.storage.add_event("trip", event["message"], detail=_finite(event), run_id=run_id)
        elif kind == "estop":
            # An e-stop that came in without the API (the e-stop port, the HAL's input): its source
            # is who asked, as the actor of a REST write is.
            source = str(event.get("source"))
            self.storage.add_event("estop", f"e-stop from {source}", actor=source, detail=_finite(event))
        elif kind == "braking":
            what = (
                f"braking ended ({event['ended']}), torque removed"
                if "ended" in event
                else f"braking to rest in {event['duration_s']:.3g} s, then torque removed"
            )
            self.storage.add_event("state", f"{what} ({event['reason']} → {event['then']})", detail=_finite(event))

    def _record_trip(self, event: dict[str, Any]) -> int:
        """Store the last 2 s of trace up to the trip as a run of kind ``trip``."""
        rows = np.concatenate(list(self._recent)) if self._recent else np.empty((0, N_COLUMNS))
        keep = rows[rows[:, COL["t_s"]] >= event["tick"] * self.dt_s - TRIP_PRE_S] if len(rows) else rows
        run_id = self.storage.create_run(
            "trip", {"code": event["code"], "axis": event["axis"], "tick": event["tick"]}, TRACE_COLUMNS
        )
        if len(keep):
            self.storage.append_trace(run_id, np.nan_to_num(keep, nan=0.0, posinf=0.0, neginf=0.0))
        self.storage.finish_run(run_id, "done", None, event["message"])
        return run_id

    def clear_fault(self) -> None:
        with self.lock:
            self.fault = None


def _finite(value: Any) -> Any:
    """JSON-safe copy: non-finite floats become None (SQLite JSON is strict)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def state_of(row: FloatArray) -> str:
    """The machine state name stored in a trace row."""
    return STATES_BY_CODE[int(row[COL["state"]])].value


def now_s() -> float:
    return time.time()
