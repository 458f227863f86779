"""The move book: ids never handed out twice, states only forward, every record in storage, safe across threads."""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

import pytest

from server.machine.refusal import Reason
from server.service.errors import LoopUnanswered, ServiceError
from server.service.move_book import FINISHED, RESTART_REASON, MoveBook
from server.service.storage import Storage
from server.service.storage_schema import SCHEMA


@pytest.fixture
def storage(tmp_path: Path) -> Storage:
    return Storage(tmp_path / "arcsync.sqlite3")


def test_a_refused_move_leaves_the_book_and_its_id_goes_to_the_next_accepted_one(storage: Storage) -> None:
    book = MoveBook(storage)
    with pytest.raises(ServiceError), book.opening([{"targets_mm": [1.0, 1.0, 1.0]}]) as (move_id,):
        assert move_id == 1
        assert book.get(1) is not None and book.get(1)["state"] == "queued"  # visible while the loop decides
        raise ServiceError(Reason.CONFLICT, "moves: the machine is disabled")
    assert book.get(1) is None
    with book.opening([{"targets_mm": [2.0, 2.0, 2.0]}]) as (move_id,):
        pass
    assert move_id == 1  # nobody was shown the refused one's id: it was never handed out
    record = book.get(1)
    assert record is not None and record["targets_mm"] == [2.0, 2.0, 2.0] and record["state"] == "queued"


def test_an_unanswered_move_keeps_its_id_since_the_loop_may_have_queued_it(storage: Storage) -> None:
    book = MoveBook(storage)
    with pytest.raises(LoopUnanswered), book.opening([{"kind": "a"}, {"kind": "b"}]) as ids:
        assert ids == [1, 2]
        raise LoopUnanswered(Reason.UNAVAILABLE, "loop: no answer to identify within 2.0 s")
    assert [m["id"] for m in book.recent(10)] == [2, 1]
    with book.opening([{"kind": "c"}]) as ids:
        assert ids == [3]


def test_a_state_never_goes_back(storage: Storage) -> None:
    book = MoveBook(storage)
    with book.opening([{}]) as (move_id,):
        pass
    book.advance(move_id, "aborted", reason="cancelled")
    # The loop's own events for the move arrive later, in the order it sent them.
    book.advance(move_id, "queued")
    book.advance(move_id, "running", started_tick=10)
    record = book.get(move_id)
    assert record is not None and record["state"] == "aborted" and record["reason"] == "cancelled"
    book.advance(move_id, "aborted", reason="cancelled", metrics={"n": 1})
    assert book.get(move_id) == {**record, "metrics": {"n": 1}}
    assert storage.get_move(move_id) == book.get(move_id)  # written through, newest record


def test_a_move_the_book_never_opened_is_entered_when_the_loop_reports_it(storage: Storage) -> None:
    book = MoveBook(storage)
    record = book.advance(41, "running", started_tick=5)
    assert record == {"id": 41, "state": "running", "started_tick": 5}
    assert book.advance(41, "done", metrics=None)["state"] == "done"


def test_ids_taken_from_many_threads_at_once_are_unique_and_follow_each_other(storage: Storage) -> None:
    book = MoveBook(storage)
    taken: list[int] = []
    lock = threading.Lock()

    def take() -> None:
        for _ in range(25):
            with book.opening([{}, {}]) as ids, lock:
                taken.extend(ids)

    threads = [threading.Thread(target=take) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(taken) == list(range(1, 1 + 200))
    assert [m["id"] for m in book.recent(3)] == [200, 199, 198]


def test_a_restart_hands_out_new_ids_and_answers_for_the_old_moves(tmp_path: Path) -> None:
    path = tmp_path / "arcsync.sqlite3"
    first = Storage(path)
    book = MoveBook(first)
    with book.opening([{"kind": "a"}, {"kind": "b"}]) as ids:
        pass
    book.advance(ids[0], "done")
    first.close()  # (a kill -9 leaves the same file: every write was its own committed transaction)
    again = Storage(path)
    assert again.end_unfinished_moves(sorted(FINISHED), RESTART_REASON) == [ids[1]]
    book = MoveBook(again)
    with book.opening([{"kind": "c"}]) as (new_id,):
        pass
    assert new_id == 3
    assert book.get(ids[0])["state"] == "done"  # type: ignore[index]
    assert book.get(ids[1]) == {**book.get(ids[1]), "state": "aborted", "reason": RESTART_REASON}  # type: ignore[dict-item]
    assert [m["id"] for m in book.recent(10)] == [3, 2, 1]


def test_a_version_1_database_is_migrated_and_its_moves_ids_are_not_reused(tmp_path: Path) -> None:
    path = tmp_path / "old.sqlite3"
    conn = sqlite3.connect(path)
    for statement in SCHEMA:
        conn.execute(statement.replace("VALUES (2)", "VALUES (1)"))
    conn.execute(
        "INSERT INTO runs (kind, state, params, columns, created_at) VALUES ('move', 'done', ?, '[]', ?)",
        ('{"move_id": 42}', "2026-12-01T00:00:00Z"),
    )
    conn.commit()
    conn.close()
    storage = Storage(path)
    assert storage.take_ids("move", 1) == [43]
