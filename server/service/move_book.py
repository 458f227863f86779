"""The move book: every move of every start, its id, what was asked and where it is now.

One owner for a move's record.  The service opens moves in it (ids are taken only for moves the
loop accepts), the recorder advances them from the loop's events (running, with its run; done,
aborted or failed, with its metrics), identification follows its own moves in it, and the REST
API lists and shows them from it.  A move's state only moves forward, here and nowhere else: the
loop's events reach the recorder up to a drain interval late, after the service may already have
marked the move cancelled, and must not bring it back.

Ids come from the storage's high-water mark (:meth:`MoveStore.take_ids`), never from this
start's memory: an id is handed out once in the life of the database, across clean restarts and
``kill -9`` alike (the audit log never names two moves by one id).  A batch the loop refuses
gives its ids back, as nobody but this block saw them; the next accepted move gets them.  Every
change of a record is written through to the storage while the book's lock is held, so the
stored record is always the newest one; a move of an earlier start answers by id from there, and
one that had not finished is marked aborted at start-up (a restart never resumes).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, Protocol

from server.service.errors import LoopUnanswered

MoveRecord = dict[str, Any]
"""A move as ``GET /api/moves/{id}`` shows it: ``id``, ``state``, what was asked (targets_mm,
profile, duration or limits, or ``kind`` for an identification's moves), ``created_at`` [s since
the epoch], and as it runs ``started_tick``, ``run_id``, ``metrics``, ``reason``."""

STATE_RANK: Mapping[str, int] = {"queued": 0, "running": 1, "stopping": 2, "done": 3, "aborted": 3, "failed": 3}
"""The order a move's states come in; a move never goes back to a lower rank."""
FINISHED: frozenset[str] = frozenset(s for s, rank in STATE_RANK.items() if rank == 3)


RESTART_REASON = "the service stopped before the move finished; a restart never resumes one"


class MoveStore(Protocol):
    """Where the book keeps its records and takes its ids (:class:`server.service.storage.Storage`)."""

    def take_ids(self, kind: str, count: int) -> list[int]: ...
    def give_back_ids(self, kind: str, ids: Sequence[int]) -> bool: ...
    def save_moves(self, records: Sequence[Mapping[str, Any]]) -> None: ...
    def get_move(self, move_id: int) -> dict[str, Any] | None: ...
    def recent_moves(self, limit: int) -> list[dict[str, Any]]: ...


class MoveBook:
    """Thread-safe: the API's request threads, the recorder's thread and identification sessions share it."""

    def __init__(self, store: MoveStore) -> None:
        self._store = store
        self._lock = threading.Lock()
        self._ids = threading.Lock()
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
            ids = self._store.take_ids("move", len(asks)) if asks else []
            with self._lock:
                for move_id, ask in zip(ids, asks, strict=True):
                    self._moves[move_id] = {"id": move_id, "state": "queued", **ask, "created_at": time.time()}
            try:
                yield ids
            except LoopUnanswered:
                self._save(ids)  # the loop may have queued them
                raise
            except BaseException:
                with self._lock:
                    for move_id in ids:
                        self._moves.pop(move_id, None)
                # Refused: nobody outside this block saw the ids (the loop did not queue the
                # moves), so they go back for the next accepted move; still under the id lock.
                self._store.give_back_ids("move", ids)
                raise
            self._save(ids)

    def _save(self, ids: Sequence[int]) -> None:
        with self._lock:
            records = [dict(self._moves[i]) for i in ids if i in self._moves]
            if records:
                self._store.save_moves(records)

    def advance(self, move_id: int, state: str, **fields: Any) -> MoveRecord:
        """Set ``fields`` of a move and move it to ``state`` unless it is already further on;
        a move the book does not know (one queued before a restart, or by the loop alone) is
        entered.  Returns a copy of the record."""
        with self._lock:
            move = self._moves.setdefault(move_id, {"id": move_id})
            if STATE_RANK.get(state, 0) >= STATE_RANK.get(move.get("state", "queued"), 0):
                move["state"] = state
            move.update({k: v for k, v in fields.items() if v is not None})
            record = dict(move)  # (a new record always takes ``state``: nothing ranks below queued)
            self._store.save_moves([record])
            return record

    def get(self, move_id: int) -> MoveRecord | None:
        """A copy of the move's record (this start's, or an earlier start's from the storage), or None."""
        with self._lock:
            move = self._moves.get(move_id)
            if move is not None:
                return dict(move)
        return self._store.get_move(move_id)

    def recent(self, limit: int) -> list[MoveRecord]:
        """The ``limit`` newest moves of every start, newest first (copies)."""
        with self._lock:
            newest = {i: dict(self._moves[i]) for i in sorted(self._moves, reverse=True)[:limit]}
        stored = {int(r["id"]): r for r in self._store.recent_moves(limit)} if limit > 0 else {}
        merged = {**stored, **newest}  # this start's records are the newest of their moves
        return [merged[i] for i in sorted(merged, reverse=True)[:limit]]
