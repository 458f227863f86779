"""Ids that are never handed out twice: a program killed with ``kill -9`` mid-move, a restart on the
same database, 20 more moves; then every id is checked over the audit log and every table.

Move ids come from a high-water mark in the database (advanced in the transaction that hands one
out), runs', programs', captures', identifications' and campaigns' from AUTOINCREMENT tables, so
nothing of an earlier start is named again by a later one; and every earlier move still answers
by its id, from the database.
"""

from __future__ import annotations

import re
import sqlite3
from collections import Counter
from pathlib import Path

import pytest

from server.client import ArcsyncClient
from tests.service_harness import TOKEN, Server, write_config

THERE = [5.0, 5.0, 5.0]
HOME = [0.0, 0.0, 0.0]
PROGRAM = [
    {"kind": "move", "targets_mm": THERE, "duration_s": 0.3},
    {"kind": "move", "targets_mm": HOME, "duration_s": 0.3},
]
MORE_MOVES = 20


def test_no_id_is_handed_out_twice_across_a_kill_and_every_old_move_answers(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    folder = tmp_path_factory.mktemp("ids")
    config = write_config(folder, server={"data_dir": "data", "console": {"enabled": False}})
    first = Server(config)
    try:
        with ArcsyncClient(first.url, TOKEN) as arc:
            first.enable()
            arc.start_program(PROGRAM, cycles=50)
            # Some moves finished, one running and more queued behind it: then the kill.
            first.wait_for(
                lambda: sum(m["state"] == "done" for m in arc.moves()) >= 3 and arc.state()["state"] == "moving",
                timeout_s=30.0,
                what="a program three moves in and moving",
            )
            before = {m["id"]: m for m in arc.moves(limit=1000)}
        first.kill9()
    finally:
        first.stop()
    assert any(m["state"] in ("queued", "running") for m in before.values())

    second = Server(config)
    try:
        with ArcsyncClient(second.url, TOKEN) as arc:
            # Every move of the first start answers by id; none that had not finished runs again.
            for move_id, move in before.items():
                again = arc.get_move(move_id)
                assert again["id"] == move_id and again["targets_mm"] == move["targets_mm"]
                assert again["state"] in ("done", "aborted"), again
            second.enable()
            new_ids = []
            for k in range(MORE_MOVES):
                answer = second.post("/api/moves", {"targets_mm": THERE if k % 2 == 0 else HOME, "duration_s": 0.2})
                assert answer.status_code == 202, answer.text
                new_ids.append(int(answer.json()["id"]))
                second.wait_move(new_ids[-1])
            assert not set(new_ids) & set(before), (sorted(before), new_ids)
            assert new_ids == sorted(new_ids) and min(new_ids) > max(before)
            events = second.get("/api/events", params={"limit": 10000}).json()
    finally:
        second.stop()

    # The audit log: "queue move N" names each move once, across both starts.
    queued = Counter(int(m.group(1)) for e in events if (m := re.fullmatch(r"queue move (\d+)", e["message"])))
    assert queued and max(queued.values()) == 1, queued.most_common(3)
    assert set(new_ids) <= set(queued)
    # Every table: a move id is one row of moves; a run's move_id names one move run once.
    db = Path(folder) / "data" / "arcsync.sqlite3"
    with sqlite3.connect(db) as conn:
        move_rows = [r[0] for r in conn.execute("SELECT id FROM moves")]
        run_moves = [
            r[0]
            for r in conn.execute("SELECT json_extract(params, '$.move_id') FROM runs WHERE kind = 'move'")
            if r[0] is not None
        ]
        (mark,) = conn.execute("SELECT last_id FROM id_marks WHERE kind = 'move'").fetchone()
    assert len(move_rows) == len(set(move_rows)) and set(before) | set(new_ids) <= set(move_rows)
    assert len(run_moves) == len(set(run_moves)), Counter(run_moves).most_common(3)
    assert mark >= max(move_rows)
