"""The move book: every move of this server's life, its id, what was asked and where it is now.

One owner for a move's record.  The service opens moves in it (ids are taken only for moves the
loop accepts), the recorder advances them from the loop's events (running, with its run; done,
aborted or failed, with its metrics), identification follows its own moves in it, and the REST
API lists and shows them from it.  A move's state only moves forward, here and nowhere else: the
loop's events reach the recorder up to a drain interval late, after the service may already have
marked the move cancelled, and must not bring it back.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator, Mapping
from typing import Any

from server.service.errors import LoopUnanswered

MoveRecord = dict[str, Any]
"""A move as ``GET /api/moves/{id}`` shows it: ``id``, ``state``, what was asked (targets_mm,
profile, duration or limits, or ``kind`` for an identification's moves), ``created_at`` [s since
the epoch], and as it runs ``started_tick``, ``run_id``, ``metrics``, ``reason``."""

STATE_RANK: Mapping[str, int] = {"queued": 0, "running": 1, "stopping": 2, "done": 3, "aborted": 3, "failed": 3}
"""The order a move's states come in; a move never goes back to a lower rank."""
FINISHED: frozenset[str] = frozenset(s for s, rank in STATE_RANK.items() if rank == 3)


class MoveBook:
    """Thread-safe: the API's request threads, the recorder's thread and identification sessions share it."""

    def __init__(self, first_id: int) -> None:
        """``first_id``: the id the next accepted move gets (one past the last one stored)."""
        self._lock = threading.Lock()
        self._ids = threading.Lock()
        self._next_id = first_id
        self._moves: dict[int, MoveRecord] = {}

    @contextlib.contextmanager
    def opening(self, asks: list[Mapping[str, Any]]) -> Iterator[list[int]]:
        """Take ids for ``asks`` (one move each, in order) and enter them as queued, for the block
        that sends them to the loop.  Held under the id lock, so ids follow each other with no
        gap: if the block raises a refusal the moves leave the book and their ids stay free; if
        the loop gave no answer (LoopUnanswered) it may have queued them, so they stay.

        The moves are entered before the block runs because the loop may start one, and the
        recorder see it running, before the loop's answer reaches the service."""
        with self._ids:
            ids = list(range(self._next_id, self._next_id + len(asks)))
            with self._lock:
                for move_id, ask in zip(ids, asks, strict=True):
                    self._moves[move_id] = {"id": move_id, "state": "queued", **ask, "created_at": time.time()}
            try:
                yield ids
            except LoopUnanswered:
                self._next_id = ids[-1] + 1 if ids else self._next_id
                raise
            except BaseException:
                with self._lock:
                    for move_id in ids:
                        self._moves.pop(move_id, None)
                raise
            self._next_id = ids[-1] + 1 if ids else self._next_id

    def advance(self, move_id: int, state: str, **fields: Any) -> MoveRecord:
        """Set ``fields`` of a move and move it to ``state`` unless it is already further on;
        a move the book does not know (one queued before a restart, or by the loop alone) is
        entered.  Returns a copy of the record."""
        with self._lock:
            move = self._moves.setdefault(move_id, {"id": move_id})
            if STATE_RANK.get(state, 0) >= STATE_RANK.get(move.get("state", "queued"), 0):
                move["state"] = state
            move.update({k: v for k, v in fields.items() if v is not None})
            return dict(move)

    def get(self, move_id: int) -> MoveRecord | None:
        """A copy of the move's record, or None."""
        with self._lock:
            move = self._moves.get(move_id)
            return None if move is None else dict(move)

    def recent(self, limit: int) -> list[MoveRecord]:
        """The ``limit`` newest moves, newest first (copies)."""
        with self._lock:
            newest = sorted(self._moves, reverse=True)[:limit]
            return [dict(self._moves[i]) for i in newest]
