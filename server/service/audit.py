"""Refusals in the audit log: what was refused, whose request it was, and why.

Every refused write is an event of kind ``refused`` (actor, the message, the HTTP status, the
request body).  Refusals are written within a budget, because a refusal costs the refused client
nothing: a script retrying a refused move in a tight loop, or anyone without the token knocking
at a write endpoint, would otherwise fill the disk through the audit log itself (an event is
~0.5 KB; 1000 refusals a second would be 43 GB a day).

- A writer's refusals (token or console): up to ``REFUSALS_BURST`` at once and
  ``REFUSALS_PER_S`` on average are written one by one, with the body (cut at
  ``MAX_BODY_CHARS``); past that they are counted per (actor, what) and written as one summary
  event at the next :meth:`RefusalAudit.flush` (the service calls it every second).
- Unauthenticated requests (401) are written without their body (it is anyone's), and at most
  one event per ``UNAUTHORIZED_WINDOW_S``: the first of a quiet period at once (a single probe
  shows up), the rest aggregated by client, method and path into the next one.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from server.service.storage import Storage

REFUSALS_PER_S = 10.0
"""Average rate of refusals written one by one [events/s]."""
REFUSALS_BURST = 50
"""Refusals written one by one in a burst before the rate applies."""
UNAUTHORIZED_WINDOW_S = 10.0
"""At most one event about unauthenticated write attempts per this many seconds."""
MAX_BODY_CHARS = 4096
"""A refused request's body is stored up to this many characters of JSON (bodies may be 64 KB)."""
MAX_KEYS = 50
"""Distinct (client, method, path) or (actor, what) counted between two events; the rest as ``other``."""


def audit_body(value: Any) -> Any:
    """A request body as storable JSON: non-finite numbers as their text (NaN is what was sent,
    and JSON cannot hold it), bytes decoded, and the whole cut to MAX_BODY_CHARS characters."""
    plain = _plain(value)
    text = json.dumps(plain, allow_nan=False, separators=(",", ":"))
    if len(text) <= MAX_BODY_CHARS:
        return plain
    return {"truncated": text[:MAX_BODY_CHARS], "chars": len(text)}


def _plain(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (bytes, bytearray)):
        return bytes(value[:MAX_BODY_CHARS]).decode("utf-8", errors="replace")
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return repr(value)


class RefusalAudit:
    """Writes refusals to the audit log within the budgets above; thread-safe."""

    def __init__(self, storage: Storage, clock: Callable[[], float] = time.monotonic) -> None:
        self.storage = storage
        self.clock = clock
        self._lock = threading.Lock()
        self._tokens = float(REFUSALS_BURST)
        self._refill_at = clock()
        self._suppressed: Counter[str] = Counter()
        self._unauthorized: Counter[str] = Counter()
        self._unauthorized_written_at = -math.inf

    def refused(self, what: str, actor: str, message: str, status: int, body: Any = None) -> None:
        """A writer's request that was refused: written now, or counted if over the budget."""
        with self._lock:
            now = self.clock()
            self._tokens = min(float(REFUSALS_BURST), self._tokens + (now - self._refill_at) * REFUSALS_PER_S)
            self._refill_at = now
            if self._tokens < 1.0:
                _count(self._suppressed, f"{actor}: {what}")
                return
            self._tokens -= 1.0
        self.storage.add_event(
            "refused",
            f"{what}: {message}",
            actor=actor,
            detail={"what": what, "status": status, "body": audit_body(body)},
        )

    def unauthorized(self, client: str, method: str, path: str, status: int = 401) -> None:
        """A write without a valid token refused (401, or 404/405/422 before the token was looked
        at): at most one event per UNAUTHORIZED_WINDOW_S."""
        with self._lock:
            _count(self._unauthorized, f"{status} {client} {method} {path}")
            if self.clock() - self._unauthorized_written_at < UNAUTHORIZED_WINDOW_S:
                return
        self._write_unauthorized()

    def flush(self) -> None:
        """Write the summaries of what was counted instead of written (the service's housekeeping)."""
        with self._lock:
            suppressed, self._suppressed = self._suppressed, Counter()
            due = self._unauthorized and self.clock() - self._unauthorized_written_at >= UNAUTHORIZED_WINDOW_S
        if suppressed:
            total = sum(suppressed.values())
            self.storage.add_event(
                "refused",
                f"{total} more refusals, over the audit budget of {REFUSALS_PER_S:g}/s, counted "
                "instead of written one by one",
                actor=None,
                detail={"counts": dict(suppressed)},
            )
        if due:
            self._write_unauthorized()

    def _write_unauthorized(self) -> None:
        with self._lock:
            counts, self._unauthorized = self._unauthorized, Counter()
            self._unauthorized_written_at = self.clock()
        if counts:
            total = sum(counts.values())
            self.storage.add_event(
                "refused",
                f"{total} write request(s) without a valid token refused (at most one such event "
                f"per {UNAUTHORIZED_WINDOW_S:g} s; bodies are not recorded)",
                actor="unauthenticated",
                detail={"counts": dict(counts)},
            )


def _count(counter: Counter[str], key: str) -> None:
    """Count ``key``, folding new keys into ``other`` once MAX_KEYS are held (a client may vary them)."""
    if key not in counter and len(counter) >= MAX_KEYS:
        key = "other"
    counter[key] += 1
