"""The scope: a triggered capture of full-rate trace rows, armed over REST, stored like a run.

A trigger is a trace column crossing a level (rising, falling or either edge), or an event: a
move starting, a trip, an e-stop.  A capture keeps ``pre_trigger_s`` of rows before the trigger's
row and ``post_trigger_s`` after it, and is stored as a run of kind ``capture`` (its trace the
rows, at the loop's full rate, exactly as the ring gave them: the same numbers the move's own run
holds for those ticks).  ``single`` disarms after one capture; ``repeat`` arms again for the next
trigger after the capture's end.

All of it runs in the API process, on the rows the recorder already reads from the ring each
drain (:meth:`Recorder.add_row_listener`) and on the events it already reads: the loop's work per
period is the same whatever is armed.  A trigger is therefore found up to one drain (~0.1 s)
after it happened; its pre-trigger rows come from a buffer of the last ``pre_trigger_s`` + 1 s.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.machine.refusal import Reason
from server.machine.trace import COL, TRACE_COLUMNS
from server.service.errors import ServiceError
from server.service.requests import ScopeArm
from server.service.storage import Storage

FloatArray = NDArray[np.float64]
log = logging.getLogger("arcsync.scope")

BUFFER_MARGIN_S = 1.0
"""Rows kept beyond the pre-trigger time [s]: an event trigger arrives up to a drain or two after its tick."""
EVENT_TRIGGERS = {"move_start", "trip", "estop"}


class Scope:
    """One arm at a time; thread-safe (the recorder's thread feeds it, request threads arm it)."""

    def __init__(self, storage: Storage, sample_period_s: float) -> None:
        self.storage = storage
        self.dt_s = sample_period_s
        self._lock = threading.Lock()
        self._arm: ScopeArm | None = None
        self._armed_at: float | None = None
        self._captures: list[int] = []
        self._buffer: deque[FloatArray] = deque()
        self._last_value: float | None = None  # the channel's last sample, for a crossing at a batch edge
        self._trigger: dict[str, Any] | None = None  # the capture under way: its trigger and rows so far
        self._rows: list[FloatArray] = []
        self._after_tick = -1  # a repeat arm looks for triggers after the last capture's end

    # ---- arming ----------------------------------------------------------------------------
    def arm(self, arm: ScopeArm) -> dict[str, Any]:
        """Arm (replacing an idle arm); refused (422) when the trigger's fields do not fit it, (409)
        while a capture is being collected."""
        check_arm(arm)
        with self._lock:
            if self._trigger is not None:
                raise ServiceError(
                    Reason.CONFLICT,
                    f"scope: a capture triggered at tick {self._trigger['tick']} is being collected; "
                    "wait for it or disarm first",
                )
            self._arm = arm
            self._armed_at = time.time()
            self._captures = []
            self._last_value = None
            self._after_tick = -1
            return self._state()

    def disarm(self) -> dict[str, Any]:
        """Disarm; a capture being collected is dropped (nothing is stored)."""
        with self._lock:
            dropped = self._trigger["tick"] if self._trigger is not None else None
            self._arm = None
            self._trigger = None
            self._rows = []
            state = self._state()
            state["dropped_trigger_tick"] = dropped
            return state

    def state(self) -> dict[str, Any]:
        with self._lock:
            return self._state()

    def _state(self) -> dict[str, Any]:
        state = "idle" if self._arm is None else "capturing" if self._trigger is not None else "armed"
        return {
            "state": state,
            "settings": None if self._arm is None else self._arm.model_dump(),
            "armed_at": self._armed_at if self._arm is not None else None,
            "trigger_tick": None if self._trigger is None else self._trigger["tick"],
            "captures": list(self._captures),
        }

    # ---- fed by the recorder ------------------------------------------------------------------
    def on_rows(self, rows: FloatArray) -> None:
        """A drain's new trace rows (k, N_COLUMNS), oldest first."""
        if not len(rows):
            return
        with self._lock:
            self._keep(rows)
            arm = self._arm
            if arm is None:
                return
            if self._trigger is None and arm.trigger == "level":
                self._find_crossing(arm, rows)
            if self._trigger is not None:
                self._collect(rows)

    def on_event(self, event: dict[str, Any]) -> None:
        """A loop event: a move's start, a trip or an e-stop may trigger an event arm."""
        kind = event.get("type")
        what = (
            "move_start"
            if kind == "move" and event.get("state") == "running"
            else "trip"
            if kind == "trip"
            else "estop"
            if kind == "state" and event.get("to") == "estop"
            else None
        )
        if what is None:
            return
        with self._lock:
            arm = self._arm
            if arm is None or arm.trigger != what or self._trigger is not None:
                return
            tick = int(event["tick"])
            if tick <= self._after_tick:
                return
            detail: dict[str, Any] = {k: event[k] for k in ("id", "code", "message", "from") if k in event}
            self._start(tick, {"event": what, **detail})
            self._collect(np.empty((0, len(TRACE_COLUMNS))))

    def _keep(self, rows: FloatArray) -> None:
        self._buffer.append(rows)
        keep_s = (self._arm.pre_trigger_s if self._arm is not None else 0.0) + BUFFER_MARGIN_S
        newest = float(rows[-1, COL["tick"]])
        while len(self._buffer) > 1 and float(self._buffer[0][-1, COL["tick"]]) < newest - keep_s / self.dt_s:
            self._buffer.popleft()

    def _find_crossing(self, arm: ScopeArm, rows: FloatArray) -> None:
        """The first row of ``rows`` at which the channel crosses the level on the armed edge."""
        assert arm.channel is not None and arm.level is not None
        values = rows[:, COL[arm.channel]]
        previous = np.concatenate(([np.nan if self._last_value is None else self._last_value], values[:-1]))
        self._last_value = float(values[-1])
        level = arm.level
        rising = (previous < level) & (values >= level)
        falling = (previous > level) & (values <= level)
        hits = rising if arm.edge == "rising" else falling if arm.edge == "falling" else rising | falling
        hits &= rows[:, COL["tick"]] > self._after_tick
        found = np.flatnonzero(hits)
        if found.size:
            i = int(found[0])
            self._start(
                int(rows[i, COL["tick"]]),
                {"channel": arm.channel, "value": float(values[i]), "previous": float(previous[i])},
            )

    def _start(self, tick: int, what: dict[str, Any]) -> None:
        assert self._arm is not None
        pre = round(self._arm.pre_trigger_s / self.dt_s)
        self._trigger = {"tick": tick, "first_tick": tick - pre, **what}
        self._rows = []
        # Everything buffered from the window's start on; _collect then adds what arrives later.
        for chunk in self._buffer:
            ticks = chunk[:, COL["tick"]]
            self._rows.append(chunk[ticks >= tick - pre])

    def _collect(self, rows: FloatArray) -> None:
        assert self._arm is not None and self._trigger is not None
        post = round(self._arm.post_trigger_s / self.dt_s)
        last_tick = self._trigger["tick"] + post
        if len(rows) and self._rows and any(len(r) for r in self._rows):
            # A level trigger's own batch is in the buffer already (added by _start).
            newest = max(float(r[-1, COL["tick"]]) for r in self._rows if len(r))
            rows = rows[rows[:, COL["tick"]] > newest]
        self._rows.append(rows)
        got = [r for r in self._rows if len(r)]
        if not got or float(got[-1][-1, COL["tick"]]) < last_tick:
            return
        data = np.concatenate(got)
        data = data[data[:, COL["tick"]] <= last_tick]
        self._store(data, last_tick)

    def _store(self, data: FloatArray, last_tick: int) -> None:
        arm, trigger = self._arm, self._trigger
        assert arm is not None and trigger is not None
        ticks = data[:, COL["tick"]]
        summary = {
            "trigger_tick": trigger["tick"],
            "trigger_t_s": trigger["tick"] * self.dt_s,
            "first_tick": int(ticks[0]),
            "last_tick": int(ticks[-1]),
            "n_rows": len(data),
            "pre_trigger_rows": int(np.count_nonzero(ticks < trigger["tick"])),
            "post_trigger_rows": int(np.count_nonzero(ticks > trigger["tick"])),
            # Fewer than asked: the ring overran, or the window reached before the server's first row.
            "complete": int(ticks[0]) <= trigger["first_tick"] and int(ticks[-1]) >= last_tick,
        }
        params = {"settings": arm.model_dump(), "trigger": trigger}
        try:
            run_id = self.storage.create_run("capture", params, TRACE_COLUMNS)
            self.storage.append_trace(run_id, data)
            self.storage.finish_run(run_id, "done", summary, _describe(arm, trigger))
            self.storage.add_event("scope", f"capture {run_id}: {_describe(arm, trigger)}", run_id=run_id)
            self._captures.append(run_id)
        except Exception:
            log.exception("scope: could not store the capture triggered at tick %s", trigger["tick"])
        self._trigger = None
        self._rows = []
        self._after_tick = last_tick
        self._last_value = None  # the channel went unwatched while collecting: no crossing from a stale sample
        if arm.mode == "single":
            self._arm = None


def check_arm(arm: ScopeArm) -> None:
    """A level trigger needs a channel and a level; an event trigger takes neither."""
    if arm.trigger == "level":
        if arm.channel is None:
            raise ServiceError(Reason.INVALID, "channel: None: a level trigger needs a channel (a trace column)")
        if arm.level is None:
            raise ServiceError(Reason.INVALID, "level: None: a level trigger needs a level (in the channel's unit)")
    elif arm.channel is not None or arm.level is not None:
        field = "channel" if arm.channel is not None else "level"
        value = arm.channel if arm.channel is not None else arm.level
        raise ServiceError(
            Reason.INVALID, f"{field}: {value!r}: trigger {arm.trigger!r} fires on an event; give no channel or level"
        )


def _describe(arm: ScopeArm, trigger: dict[str, Any]) -> str:
    if arm.trigger == "level":
        return f"{arm.channel} {arm.edge} through {arm.level:g} at tick {trigger['tick']}"
    return f"{arm.trigger} at tick {trigger['tick']}"
