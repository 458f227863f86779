"""What the loop's shared memory says, read without the loop: for ``/api/state`` and its neighbours.

:class:`LoopView` reads the loop's blocks (the telemetry ring, the status block, the machine's
status snapshot) and the data directory's free disk, and nothing else: no pipe to the loop, no
database.  The service holds one; the state server (:mod:`server.api.state_server`), a process
of its own, builds another on the same blocks, so the two render the same ``/api/state`` from
the same code.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from server.loop.shared import BUSY_COL, COMPUTE_COL, HAL_COL, PERIOD_COL, SharedSnapshot, StatusBlock, TelemetryRing
from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.retention import RetentionPolicy, free_disk_mb

LOOP_STATS_MAX_AGE_S = 0.2
"""``loop`` figures of ``/api/state`` and ``/metrics`` are recomputed at most this often [s]: they
summarise 5 s of periods, and at 200 requests/s recomputing them per request cost a millisecond each."""


class LoopView:
    """The loop's figures and the machine's status as its shared memory holds them.

    ``hal_kind`` is the config's ``hal.kind``, ``stall_timeout_s`` its ``loop.stall_timeout_s`` [s]
    (values, not the config: the state server reads no config).  ``loop_alive`` says whether the
    loop process runs (its parent asks the process object; another process looks it up by pid).
    Not thread-safe for writers, but every method only reads shared memory and replaces its caches
    whole, so concurrent readers are fine.
    """

    def __init__(
        self,
        hal_kind: str,
        stall_timeout_s: float,
        dt_s: float,
        data_dir: Path,
        retention: RetentionPolicy,
        ring: TelemetryRing,
        status: StatusBlock,
        snapshot: SharedSnapshot,
        loop_alive: Callable[[], bool],
    ) -> None:
        self.hal_kind = hal_kind
        self.stall_timeout_s = stall_timeout_s
        self.dt_s = dt_s
        self.data_dir = data_dir
        self.retention = retention
        self.ring = ring
        self.status = status
        self.snapshot = snapshot
        self.loop_alive = loop_alive
        self.loop_stats_cache: tuple[float, dict[str, Any]] | None = None
        self._parsed: tuple[int, dict[str, Any]] = (-1, {})

    def latest(self) -> np.ndarray:
        """The newest trace row (1-D, the ring's columns); refused (unavailable) before the first."""
        rows = self.ring.latest(1)
        if not len(rows):
            raise ServiceError(Reason.UNAVAILABLE, "loop: no telemetry yet")
        row: np.ndarray = rows[-1]
        return row

    def machine_status(self) -> dict[str, Any]:
        """The machine's status (as the ``status`` command answers it) without a round trip: the
        loop's latest published snapshot plus the tick and peak following error of the status block."""
        got = self.snapshot.read()
        if got is None:
            raise ServiceError(Reason.UNAVAILABLE, "loop: no status published yet")
        seq, document = got
        if seq != self._parsed[0]:
            self._parsed = (seq, json.loads(document))
        status = dict(self._parsed[1])
        status["tick"] = int(self.status.tick)
        status["peak_following_error_mm"] = [float(x) for x in self.status.peak_following_error_mm]
        return status

    def loop_stalled(self) -> dict[str, Any] | None:
        """A ``loop_stalled`` fault while the loop's heartbeat is older than ``loop.stall_timeout_s``
        (the loop stopped, hung or died), else None.  Not latched here: the API cannot disable a
        HAL that only the loop drives, so it reports what it sees and refuses writes meanwhile."""
        age_s = time.time() - self.status.alive
        limit_s = self.stall_timeout_s
        alive = self.loop_alive()
        if age_s <= limit_s and alive:
            return None
        return {
            "code": "loop_stalled",
            "axis": None,
            "heartbeat_age_s": round(age_s, 4),
            "message": f"the loop's heartbeat is {age_s * 1e3:.0f} ms old (limit {limit_s * 1e3:.0f} ms); "
            f"the loop process is {'alive' if alive else 'not running'}",
        }

    def loop_stats(self) -> dict[str, Any]:
        """Loop figures over the last 5 s of ring rows, cached for LOOP_STATS_MAX_AGE_S; counters always fresh."""
        now = time.monotonic()
        cached = self.loop_stats_cache
        if cached is None or now - cached[0] > LOOP_STATS_MAX_AGE_S:
            cached = (now, self._window_stats())
            self.loop_stats_cache = cached
        st = self.status
        return {
            "rate_hz": 1.0 / self.dt_s,
            "cycles": int(st.cycles),
            "late_periods": int(st.late_periods),
            "overruns": int(st.overruns),
            **cached[1],
            "realtime": bool(st.realtime),
        }

    def _window_stats(self) -> dict[str, Any]:
        window = self.ring.latest(5000, columns=(PERIOD_COL, COMPUTE_COL, BUSY_COL, HAL_COL))
        if not len(window):
            window = np.array([[self.dt_s * 1e6, 0.0, 0.0, 0.0]])
        periods = window[1:, 0] if len(window) > 1 else window[:, 0]
        p99 = np.percentile(window[:, 1:], 99, axis=0)
        return {
            "p99_period_us": float(np.percentile(periods, 99)),
            "p99_jitter_us": float(np.percentile(np.abs(periods - self.dt_s * 1e6), 99)),
            "p99_compute_us": float(p99[0]),
            "p99_busy_us": float(p99[1]),
            "p99_hal_us": float(p99[2]),
            "window_periods": len(periods),
        }

    def bus_stats(self, status: dict[str, Any]) -> dict[str, Any]:
        """The CANopen HAL's counters: SYNC cycles, cycles whose TPDOs missed their deadline, the
        longest run of such cycles, each node's heartbeat age [s], and the last EMCY decoded."""
        hal = self.status.hal_counters
        return {
            "cycles": int(hal[0]),
            "late_tpdo_cycles": int(hal[1]),
            "longest_late_run": int(hal[2]),
            "heartbeat_age_s": [round(float(x), 4) for x in hal[3:6]],
            "last_emcy": status.get("last_emcy"),
        }

    def storage_status(self) -> dict[str, Any]:
        """Free disk on the data directory's filesystem against its floor (for /api/state and /healthz)."""
        free_mb = free_disk_mb(self.data_dir)
        return {
            "free_disk_mb": round(free_mb, 1),
            "min_free_disk_mb": self.retention.min_free_disk_mb,
            "low_disk": not free_mb >= self.retention.min_free_disk_mb,
            "max_trace_mb": self.retention.max_trace_mb,
            "retention_days": self.retention.retention_days,
        }
