"""The move book: ids only for accepted moves, states only forward, safe across threads."""

from __future__ import annotations

import threading

import pytest

from server.machine.refusal import Reason
from server.service.errors import LoopUnanswered, ServiceError
from server.service.move_book import MoveBook


def test_a_refused_move_leaves_the_book_and_its_id_goes_to_the_next_accepted_one() -> None:
    book = MoveBook(first_id=7)
    with pytest.raises(ServiceError), book.opening([{"targets_mm": [1.0, 1.0, 1.0]}]) as (move_id,):
        assert move_id == 7
        assert book.get(7) is not None and book.get(7)["state"] == "queued"  # visible while the loop decides
        raise ServiceError(Reason.CONFLICT, "moves: the machine is disabled")
    assert book.get(7) is None
    with book.opening([{"targets_mm": [2.0, 2.0, 2.0]}]) as (move_id,):
        pass
    assert move_id == 7
    record = book.get(7)
    assert record is not None and record["targets_mm"] == [2.0, 2.0, 2.0] and record["state"] == "queued"


def test_an_unanswered_move_keeps_its_id_since_the_loop_may_have_queued_it() -> None:
    book = MoveBook(first_id=1)
    with pytest.raises(LoopUnanswered), book.opening([{"kind": "a"}, {"kind": "b"}]) as ids:
        assert ids == [1, 2]
        raise LoopUnanswered(Reason.UNAVAILABLE, "loop: no answer to identify within 2.0 s")
    assert [m["id"] for m in book.recent(10)] == [2, 1]
    with book.opening([{"kind": "c"}]) as ids:
        assert ids == [3]


def test_a_state_never_goes_back() -> None:
    book = MoveBook(first_id=1)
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


def test_a_move_the_book_never_opened_is_entered_when_the_loop_reports_it() -> None:
    book = MoveBook(first_id=1)
    record = book.advance(41, "running", started_tick=5)
    assert record == {"id": 41, "state": "running", "started_tick": 5}
    assert book.advance(41, "done", metrics=None)["state"] == "done"


def test_ids_taken_from_many_threads_at_once_are_unique_and_follow_each_other() -> None:
    book = MoveBook(first_id=100)
    taken: list[int] = []
    lock = threading.Lock()

    def take() -> None:
        for _ in range(50):
            with book.opening([{}, {}]) as ids, lock:
                taken.extend(ids)

    threads = [threading.Thread(target=take) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(taken) == list(range(100, 100 + 400))
    assert [m["id"] for m in book.recent(3)] == [499, 498, 497]
