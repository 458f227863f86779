"""The SQLite storage: real database files in tmp_path, nothing mocked.

Covers the round trip of runs, trace chunks and metrics, the pragmas, the exact CSV export, the
start-up marking of interrupted runs, the event log, argument checking, and durability against
``kill -9`` of a process that is recording.
"""

from __future__ import annotations

import csv
import json
import os
import queue
import re
import signal
import sqlite3
import subprocess
import sys
import textwrap
import threading
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from arcsync_core.errors import ArcsyncError
from server.service.storage import INTERRUPTED_MESSAGE, SCHEMA_VERSION, NotFound, Storage, StorageError

COLUMNS = ["t_s", "x_mm", "y_mm"]
ISO_MS = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}\+00:00$")

# Doubles whose text form is easy to get wrong: shortest-repr cases, subnormals, extremes, -0.0.
TRICKY = [0.1, 0.2, 1 / 3, 1e-300, -0.0, 0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, -123.456]


@pytest.fixture
def db(tmp_path: Path) -> Iterator[Storage]:
    storage = Storage(tmp_path / "arcsync.db")
    yield storage
    storage.close()


def bits(a: np.ndarray[Any, Any]) -> bytes:
    """The exact bytes of a float64 array, so -0.0 and 0.0 (and NaN) compare by bit pattern."""
    return np.ascontiguousarray(a, dtype="<f8").tobytes()


def test_errors_belong_to_the_hierarchy() -> None:
    assert issubclass(StorageError, ArcsyncError)
    assert issubclass(NotFound, StorageError)


def test_run_round_trip_with_chunks_and_metrics(db: Storage) -> None:
    params = {"axis": [0, 1, 2], "distance_mm": 12.5, "profile": "cycloidal", "nested": {"ok": True}}
    run_id = db.create_run("move", params, COLUMNS)
    run = db.get_run(run_id)
    assert run["id"] == run_id
    assert run["kind"] == "move"
    assert run["state"] == "running"
    assert run["params"] == params
    assert run["columns"] == COLUMNS
    assert run["metrics"] is None and run["message"] is None and run["ended_at"] is None
    assert run["n_samples"] == 0
    assert ISO_MS.match(run["created_at"]), run["created_at"]
    created = datetime.fromisoformat(run["created_at"])
    assert abs((datetime.now(UTC) - created).total_seconds()) < 60

    rng = np.random.default_rng(0)
    a = rng.standard_normal((200, 3))
    b = rng.standard_normal((7, 3))
    db.append_trace(run_id, a)
    db.append_trace(run_id, np.empty((0, 3)))  # stores nothing
    db.append_trace(run_id, b.astype(np.float32))  # any real dtype is widened to float64
    assert db.get_run(run_id)["n_samples"] == 207
    columns, data = db.trace(run_id)
    assert columns == COLUMNS
    assert data.dtype == np.float64 and data.shape == (207, 3)
    assert bits(data) == bits(np.vstack([a, b.astype(np.float32).astype(np.float64)]))
    data[0, 0] = 99.0  # the result is the caller's own, writable copy

    metrics = {"max_tracking_error_mm": 0.0123, "per_axis": {"peak_command_v": [1.0, 2.5, -3.0]}, "ok": True}
    db.finish_run(run_id, "done", metrics, "finished cleanly")
    run = db.get_run(run_id)
    assert run["state"] == "done"
    assert run["metrics"] == metrics
    assert run["message"] == "finished cleanly"
    assert ISO_MS.match(run["ended_at"])
    assert run["ended_at"] >= run["created_at"]

    # Everything is in the file, not just in this connection.
    db.close()
    with Storage(db.path) as again:
        assert again.get_run(run_id) == run
        assert bits(again.trace(run_id)[1]) == bits(np.vstack([a, b.astype(np.float32).astype(np.float64)]))


def test_metrics_accept_numpy_scalars_and_arrays(db: Storage) -> None:
    run_id = db.create_run("identify", {}, ["u"])
    db.finish_run(run_id, "done", {"rms": np.float64(0.5), "n": np.int64(3), "axes": np.array([1.0, 2.0])})
    assert db.get_run(run_id)["metrics"] == {"rms": 0.5, "n": 3, "axes": [1.0, 2.0]}


def test_chunks_are_one_row_each_in_little_endian(db: Storage) -> None:
    run_id = db.create_run("move", {}, COLUMNS)
    chunk = np.arange(12, dtype=np.float64).reshape(4, 3)
    db.append_trace(run_id, chunk)
    db.append_trace(run_id, chunk + 100)
    with sqlite3.connect(db.path) as raw:
        rows = raw.execute("SELECT seq, n_rows, data FROM trace_chunks WHERE run_id = ? ORDER BY seq", (run_id,))
        stored = rows.fetchall()
    assert [(s, n) for s, n, _ in stored] == [(0, 4), (1, 4)]
    assert stored[0][2] == chunk.astype("<f8").tobytes()


def test_list_runs_newest_first_with_filters(db: Storage) -> None:
    ids = [db.create_run("move" if i % 2 == 0 else "identify", {"i": i}, ["a"]) for i in range(6)]
    db.finish_run(ids[0], "done")
    db.finish_run(ids[2], "failed", message="drive fault")
    assert [r["id"] for r in db.list_runs()] == ids[::-1]
    assert [r["id"] for r in db.list_runs(limit=2)] == [ids[5], ids[4]]
    assert [r["id"] for r in db.list_runs(limit=2, offset=2)] == [ids[3], ids[2]]
    assert [r["id"] for r in db.list_runs(kind="move")] == [ids[4], ids[2], ids[0]]
    assert [r["id"] for r in db.list_runs(state="running")] == [ids[5], ids[4], ids[3], ids[1]]
    assert [r["id"] for r in db.list_runs(kind="move", state="failed")] == [ids[2]]
    assert db.list_runs(kind="nothing") == []
    assert db.list_runs()[0] == db.get_run(ids[5])


def test_wal_and_pragmas_are_on(db: Storage) -> None:
    run_id = db.create_run("move", {}, ["a"])
    db.append_trace(run_id, np.zeros((1, 1)))
    # journal_mode is a property of the file: another connection sees it.
    with sqlite3.connect(db.path) as other:
        assert other.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert other.execute("SELECT version FROM schema_version").fetchall() == [(SCHEMA_VERSION,)]
    assert Path(str(db.path) + "-wal").exists()
    # synchronous and foreign_keys are per connection: check the storage's own.
    conn = db._conn
    assert conn.execute("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL
    assert conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1


def test_parent_directory_is_created(tmp_path: Path) -> None:
    path = tmp_path / "a" / "b" / "runs.db"
    with Storage(str(path)) as storage:
        assert storage.list_runs() == []
    assert path.is_file()


def test_csv_parses_back_exactly(db: Storage) -> None:
    rng = np.random.default_rng(1)
    wide = rng.standard_normal((500, 3)) * 10.0 ** rng.integers(-300, 300, size=(500, 3))
    tricky = np.array([*TRICKY, np.inf, -np.inf, np.nan, 1e22, -1e-5], dtype=np.float64).reshape(-1, 3)
    run_id = db.create_run("move", {}, COLUMNS)
    db.append_trace(run_id, tricky)
    db.append_trace(run_id, wide)
    lines = db.trace_csv(run_id)
    assert not isinstance(lines, list)  # an iterator, not a materialised CSV
    first = next(lines)
    assert first == "t_s,x_mm,y_mm\n"
    rest = list(lines)
    assert all(line.endswith("\n") and line.count("\n") == 1 for line in rest)
    parsed = list(csv.reader([first, *rest]))
    assert parsed[0] == COLUMNS
    back = np.array([[float(v) for v in row] for row in parsed[1:]], dtype=np.float64)
    _, stored = db.trace(run_id)
    assert back.shape == stored.shape == (len(tricky) + len(wide), 3)
    assert bits(back) == bits(stored) == bits(np.vstack([tricky, wide]))
    # -0.0 keeps its sign through the text form.
    assert rest[1].split(",")[1] == "-0.0"
    assert np.signbit(back[1, 1])


def test_csv_and_trace_of_an_empty_run(db: Storage) -> None:
    run_id = db.create_run("move", {}, COLUMNS)
    assert list(db.trace_csv(run_id)) == ["t_s,x_mm,y_mm\n"]
    columns, data = db.trace(run_id)
    assert columns == COLUMNS and data.shape == (0, 3) and data.dtype == np.float64


def test_csv_of_a_recording_run_is_the_prefix_at_the_call(db: Storage) -> None:
    run_id = db.create_run("move", {}, ["a"])
    db.append_trace(run_id, np.ones((3, 1)))
    lines = db.trace_csv(run_id)
    assert next(lines) == "a\n"
    db.append_trace(run_id, np.full((5, 1), 2.0))  # appends still work while a download is open
    assert list(lines) == ["1.0\n"] * 3


def test_interrupted_marking_survives_reopen(tmp_path: Path) -> None:
    path = tmp_path / "arcsync.db"
    storage = Storage(path)
    done = storage.create_run("move", {}, ["a"])
    storage.finish_run(done, "done")
    lost = [storage.create_run("move", {}, ["a"]), storage.create_run("identify", {}, ["a"])]
    storage.append_trace(lost[0], np.zeros((10, 1)))
    storage.close()  # the "server" stops without finishing the two runs

    with Storage(path) as storage:
        assert storage.mark_interrupted() == lost
        assert storage.mark_interrupted() == []
    with Storage(path) as storage:
        for run_id in lost:
            run = storage.get_run(run_id)
            assert run["state"] == "interrupted"
            assert run["message"] == INTERRUPTED_MESSAGE
            assert ISO_MS.match(run["ended_at"])
        assert storage.get_run(lost[0])["n_samples"] == 10
        assert storage.get_run(done)["state"] == "done"
        assert storage.get_run(done)["message"] is None
        with pytest.raises(StorageError, match="interrupted"):
            storage.append_trace(lost[0], np.zeros((1, 1)))
        with pytest.raises(StorageError, match="already interrupted"):
            storage.finish_run(lost[1], "done")


def test_events_order_filter_and_json(db: Storage) -> None:
    run_id = db.create_run("move", {}, ["a"])
    e1 = db.add_event("write", "set kp", actor="alice", before={"kp": [1.0, 2.0, 3.0]}, after={"kp": [1.5, 2.0, 3.0]})
    e2 = db.add_event("state", "armed")
    e3 = db.add_event("trip", "following error", detail={"axis": 1, "error_mm": 0.8}, run_id=run_id)
    e4 = db.add_event("write", "set ki", before=0, after=[1, "x", None])
    assert e1 < e2 < e3 < e4

    events = db.list_events()
    assert [e["id"] for e in events] == [e1, e2, e3, e4]
    first = events[0]
    assert set(first) == {"id", "ts", "kind", "message", "actor", "before", "after", "detail", "run_id"}
    assert first["kind"] == "write" and first["message"] == "set kp" and first["actor"] == "alice"
    assert first["before"] == {"kp": [1.0, 2.0, 3.0]} and first["after"] == {"kp": [1.5, 2.0, 3.0]}
    assert first["detail"] is None and first["run_id"] is None
    assert ISO_MS.match(first["ts"])
    assert events[2]["detail"] == {"axis": 1, "error_mm": 0.8} and events[2]["run_id"] == run_id
    assert events[3]["before"] == 0 and events[3]["after"] == [1, "x", None]

    assert [e["id"] for e in db.list_events(since_id=e2)] == [e3, e4]
    assert [e["id"] for e in db.list_events(kind="write")] == [e1, e4]
    assert [e["id"] for e in db.list_events(kind="write", since_id=e1)] == [e4]
    assert [e["id"] for e in db.list_events(limit=2)] == [e1, e2]
    assert db.list_events(since_id=e4) == []

    # None stays SQL NULL, not the JSON text "null"; values are strict JSON text.
    with sqlite3.connect(db.path) as raw:
        row = raw.execute("SELECT before, after, detail FROM events WHERE id = ?", (e2,)).fetchone()
        assert row == (None, None, None)
        before = raw.execute("SELECT before FROM events WHERE id = ?", (e1,)).fetchone()[0]
        assert json.loads(before) == {"kp": [1.0, 2.0, 3.0]}


def test_events_from_many_threads_keep_unique_ascending_ids(db: Storage) -> None:
    run_ids = [db.create_run("move", {}, ["a", "b"]) for _ in range(4)]

    def work(k: int) -> None:
        for i in range(25):
            db.add_event("move", f"thread {k} step {i}", detail={"k": k, "i": i})
            db.append_trace(run_ids[k], np.full((2, 2), float(i)))

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    events = db.list_events(limit=10000)
    assert len(events) == 100
    assert [e["id"] for e in events] == sorted({e["id"] for e in events})
    for k, run_id in enumerate(run_ids):
        mine = [e["detail"]["i"] for e in events if e["detail"]["k"] == k]
        assert mine == list(range(25))  # each thread's events in its own order
        _, data = db.trace(run_id)
        assert data[:, 0].tolist() == [float(i) for i in range(25) for _ in range(2)]


def test_wrong_row_shape_names_expected_and_got(db: Storage) -> None:
    run_id = db.create_run("move", {}, COLUMNS)
    with pytest.raises(StorageError, match=r"\(k, 3\), got \(10, 2\)"):
        db.append_trace(run_id, np.zeros((10, 2)))
    with pytest.raises(StorageError, match=r"\(k, 3\), got \(3,\)"):
        db.append_trace(run_id, np.zeros(3))
    with pytest.raises(StorageError, match="dtype"):
        db.append_trace(run_id, np.zeros((1, 3), dtype=complex))
    assert db.get_run(run_id)["n_samples"] == 0


def test_state_rules(db: Storage) -> None:
    run_id = db.create_run("move", {}, ["a"])
    with pytest.raises(StorageError, match="not one of"):
        db.finish_run(run_id, "running")
    with pytest.raises(StorageError, match="not one of"):
        db.finish_run(run_id, "finished")  # type: ignore[arg-type]
    db.finish_run(run_id, "aborted", message="operator stop")
    with pytest.raises(StorageError, match="already aborted"):
        db.finish_run(run_id, "done")
    with pytest.raises(StorageError, match="aborted"):
        db.append_trace(run_id, np.zeros((1, 1)))
    assert db.get_run(run_id)["message"] == "operator stop"


def test_unknown_run_is_not_found(db: Storage) -> None:
    with pytest.raises(NotFound, match="run 42"):
        db.get_run(42)
    with pytest.raises(NotFound):
        db.append_trace(42, np.zeros((1, 1)))
    with pytest.raises(NotFound):
        db.finish_run(42, "done")
    with pytest.raises(NotFound):
        db.trace(42)
    with pytest.raises(NotFound):
        db.trace_csv(42)  # raised by the call itself, before any line is produced
    with pytest.raises(NotFound):
        db.add_event("move", "x", run_id=42)
    assert db.list_events() == []


@pytest.mark.parametrize(
    ("metrics", "key"),
    [
        ({"rms": float("nan")}, "metrics.rms"),
        ({"peak": float("inf")}, "metrics.peak"),
        ({"per_axis": {"max": [0.1, float("-inf"), 0.2]}}, r"metrics.per_axis.max\[1\]"),
        ({"rms": np.float64("nan")}, "metrics.rms"),
    ],
)
def test_non_finite_metrics_are_refused_naming_the_key(db: Storage, metrics: dict[str, Any], key: str) -> None:
    run_id = db.create_run("move", {}, ["a"])
    with pytest.raises(StorageError, match=key):
        db.finish_run(run_id, "done", metrics)
    assert db.get_run(run_id)["state"] == "running"  # nothing half-written
    db.finish_run(run_id, "done", {"rms": 0.1})


def test_bad_arguments_are_refused(db: Storage) -> None:
    with pytest.raises(StorageError, match=r"params\.gain"):
        db.create_run("move", {"gain": float("nan")}, ["a"])
    with pytest.raises(StorageError, match="cannot be stored as JSON"):
        db.create_run("move", {"when": object()}, ["a"])
    with pytest.raises(StorageError, match="key 1"):
        db.create_run("move", {1: "x"}, ["a"])  # type: ignore[dict-item]
    with pytest.raises(StorageError, match="columns"):
        db.create_run("move", {}, "xyz")
    with pytest.raises(StorageError, match="columns"):
        db.create_run("move", {}, [])
    with pytest.raises(StorageError, match="duplicate"):
        db.create_run("move", {}, ["a", "a"])
    with pytest.raises(StorageError, match="comma"):
        db.create_run("move", {}, ["a,b"])
    with pytest.raises(StorageError, match="kind"):
        db.create_run("", {}, ["a"])
    bad_runs: list[dict[str, Any]] = [{"limit": 0}, {"limit": 10001}, {"limit": True}, {"offset": -1}, {"state": "x"}]
    for kwargs in bad_runs:
        with pytest.raises(StorageError):
            db.list_runs(**kwargs)
    assert len(db.list_runs(limit=10000)) == 0
    bad_events: list[dict[str, Any]] = [{"limit": 0}, {"limit": 10001}, {"since_id": -1}, {"since_id": 1.5}]
    for kwargs in bad_events:
        with pytest.raises(StorageError):
            db.list_events(**kwargs)
    with pytest.raises(StorageError, match="detail"):
        db.add_event("fault", "x", detail={"v": float("nan")})
    assert db.list_runs() == [] and db.list_events() == []


def test_closed_storage_refuses_calls(tmp_path: Path) -> None:
    storage = Storage(tmp_path / "x.db")
    storage.close()
    storage.close()
    with pytest.raises(StorageError, match="closed"):
        storage.list_runs()


def test_foreign_files_are_refused(tmp_path: Path) -> None:
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not a database, just some bytes" * 100)
    with pytest.raises(StorageError, match=r"junk\.db"):
        Storage(junk)
    newer = tmp_path / "newer.db"
    Storage(newer).close()
    with sqlite3.connect(newer) as raw:
        raw.execute(f"UPDATE schema_version SET version = {SCHEMA_VERSION + 1}")
    with pytest.raises(StorageError, match="schema version"):
        Storage(newer)


CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from server.service.storage import Storage

    storage = Storage(sys.argv[1])
    run_id = storage.create_run("move", {"child": True}, ["i", "x", "y"])
    print("run", run_id, flush=True)
    total = 0
    chunk = 0
    while True:
        rows = np.full((200, 3), float(chunk))
        storage.append_trace(run_id, rows)
        total += len(rows)
        chunk += 1
        print("appended", total, flush=True)
        time.sleep(0.02)
    """
)


def test_committed_chunks_survive_kill_9(tmp_path: Path, root: Path) -> None:
    path = tmp_path / "killed.db"
    env = {**os.environ, "PYTHONPATH": str(root)}
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)],
        cwd=root,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put("")  # EOF

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    run_id = None
    announced = 0
    appends = 0
    try:
        while appends < 5:
            try:
                line = lines.get(timeout=15)
            except queue.Empty:
                pytest.fail("the child printed nothing for 15 s")
            if not line:
                assert proc.stderr is not None
                pytest.fail(f"the child exited early: {proc.stderr.read()}")
            word, number = line.split()
            if word == "run":
                run_id = int(number)
            else:
                assert word == "appended"
                announced = int(number)
                appends += 1
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    reader.join(timeout=5)
    # Lines printed between our last read and the kill announce later commits: take the last one.
    while True:
        try:
            line = lines.get_nowait()
        except queue.Empty:
            break
        if line.startswith("appended"):
            announced = int(line.split()[1])
    assert run_id is not None

    with Storage(path) as storage:
        assert storage.get_run(run_id)["state"] == "running"
        assert storage.mark_interrupted() == [run_id]
        run = storage.get_run(run_id)
        assert run["state"] == "interrupted"
        assert run["message"] == INTERRUPTED_MESSAGE
        assert run["n_samples"] >= announced >= 5 * 200
        columns, data = storage.trace(run_id)
        assert columns == ["i", "x", "y"]
        # Only whole chunks, in order: chunk k holds 200 rows of the value k.
        assert data.shape == (run["n_samples"], 3) and len(data) % 200 == 0
        expected = np.repeat(np.arange(len(data) // 200, dtype=np.float64), 200)
        assert np.array_equal(data[:, 0], expected)
        assert np.array_equal(data, np.repeat(expected[:, None], 3, axis=1))
