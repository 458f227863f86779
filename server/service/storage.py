"""SQLite storage of runs (with their full-rate traces and metrics) and of the audit/event log.

Standard library :mod:`sqlite3` plus numpy, no ORM.  One :class:`Storage` owns two connections
that the API's threads share, each behind its own :class:`threading.Lock`: one for writes, one
for reads.  In WAL mode a reader sees the last committed state without waiting for a writer, so
listing events never queues behind a trace append or a WAL checkpoint (under API load, sharing
one connection made reads wait up to ~0.8 s).  Every public method holds its lock as briefly as
it can, and every write is its own committed transaction.

Traces are stored as chunks: each :meth:`Storage.append_trace` call becomes one row holding a
little-endian float64 blob of shape ``(k, n_columns)``.  Appending a chunk every ~0.2 s keeps the
row count low (5 rows per second instead of 1000) while bounding what a ``kill -9`` can lose to
the last un-appended chunk.

Durability: the database runs in WAL mode with ``synchronous=NORMAL``.  A committed transaction
then survives the death of the process (the WAL is in the OS page cache, which outlives us);
only a power cut or a kernel crash may lose the last few commits.  That is the trade the console
wants: 1 kHz recording without an fsync per chunk.

Space: deleting rows does not shrink an SQLite file, it frees pages for the next inserts.  A new
file is created with ``auto_vacuum=INCREMENTAL``, and :meth:`Storage.reclaim` hands freed pages
back to the filesystem a bounded number at a time (measured on this host: 100 MB of 25 kB trace
chunks, 50 MB deleted; inserts cost 0.11-0.13 ms per chunk either way, and reclaiming the 50 MB
took 0.24 s).  Without it retention would keep the trace store bounded inside the file but could
never give space back, so a nearly full disk would stay nearly full.  A file made before this
keeps ``auto_vacuum=NONE`` (changing it needs a full VACUUM, a rewrite that needs as much free
space again, exactly what is missing when it matters); there the freed pages are reused by new
traces, so the file stops growing at its high-water mark.

JSON columns (params, columns, metrics, before/after/detail) are written strictly: NaN and
infinity are refused with a :class:`StorageError` naming the offending key, because they are not
JSON and the browser's ``JSON.parse`` would choke on what Python's ``json`` happily writes.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.service.storage_schema import (
    BLOB_DTYPE,
    FINAL_STATES,
    INTERRUPTED_MESSAGE,
    MAX_LIMIT,
    MIGRATIONS,
    MOVES_SCHEMA,
    RUN_SELECT,
    RUN_STATES,
    SCHEMA,
    SCHEMA_VERSION,
    FloatArray,
    NotFound,
    RunState,
    StorageError,
    check_columns,
    check_id,
    check_int,
    check_text,
    decode_chunk,
    dumps,
    dumps_or_null,
    event_dict,
    format_row,
    now_iso,
    run_dict,
)

__all__ = [
    "FINAL_STATES",
    "INTERRUPTED_MESSAGE",
    "MAX_LIMIT",
    "RUN_STATES",
    "SCHEMA_VERSION",
    "FloatArray",
    "NotFound",
    "RunState",
    "Storage",
    "StorageError",
]


class Storage:
    """The arcsync database: runs, their trace chunks and metrics, and the audit/event log."""

    def __init__(self, path: Path | str) -> None:
        """Open (or create) the database file at ``path``, creating its parent directory."""
        self.path = Path(path)
        self._lock = threading.Lock()
        self._read_lock = threading.Lock()
        self._closed = False
        self._writes = 0
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # isolation_level=None: no implicit transactions, so every BEGIN/COMMIT below is ours
            # and a write is durable exactly when the method returns.  timeout: another process
            # (a CLI export, a backup) may briefly hold the write lock.
            self._conn = sqlite3.connect(self.path, timeout=5.0, isolation_level=None, check_same_thread=False)
        except (OSError, sqlite3.Error) as exc:
            raise StorageError(f"{self.path}: cannot open the database: {exc}") from exc
        self._conn.row_factory = sqlite3.Row
        try:
            self._setup()
            # Opened after the schema exists. query_only: this connection can never write.
            self._read_conn = sqlite3.connect(self.path, timeout=5.0, isolation_level=None, check_same_thread=False)
            self._read_conn.row_factory = sqlite3.Row
            self._read_conn.execute("PRAGMA query_only=ON")
        except BaseException:
            self._conn.close()
            self._closed = True
            raise

    def _setup(self) -> None:
        """Set the pragmas and create (or check) the schema."""
        try:
            # Before anything else touches a new file (it only takes effect there; an existing file
            # keeps its mode): deleted runs can then be given back to the filesystem by
            # reclaim(), which is what lifts a low-disk refusal.  See the module docstring.
            self._conn.execute("PRAGMA auto_vacuum=INCREMENTAL")
            # journal_mode must be set outside a transaction; it persists in the file, the other
            # two pragmas are per connection.
            mode = self._conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            self._conn.execute("PRAGMA synchronous=NORMAL")
            self._conn.execute("PRAGMA foreign_keys=ON")
        except sqlite3.DatabaseError as exc:
            raise StorageError(f"{self.path}: not a usable SQLite database: {exc}") from exc
        if str(mode).lower() != "wal":
            # Without WAL a reader (a CSV download) would block the 1 kHz writer: fail at start-up.
            raise StorageError(f"{self.path}: the database refused WAL mode (journal_mode is {mode!r})")
        # One IMMEDIATE transaction for check-and-create, so two processes starting at once cannot
        # both see an empty file and both create the schema.
        with self._transaction() as conn:
            has_version = conn.execute(
                "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'schema_version'"
            ).fetchone()
            if has_version is None:
                tables = conn.execute(
                    "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'"
                ).fetchall()
                if tables:
                    names = sorted(t[0] for t in tables)
                    raise StorageError(
                        f"{self.path}: has tables {names} but no schema_version: not an arcsync database"
                    )
                for statement in (*SCHEMA, *MOVES_SCHEMA):
                    conn.execute(statement)
            else:
                versions = [r[0] for r in conn.execute("SELECT version FROM schema_version")]
                while len(versions) == 1 and versions[0] in MIGRATIONS:
                    for statement in MIGRATIONS[versions[0]]:
                        conn.execute(statement)
                    versions = [r[0] for r in conn.execute("SELECT version FROM schema_version")]
                if versions != [SCHEMA_VERSION]:
                    raise StorageError(
                        f"{self.path}: schema version {versions}, but this arcsync reads version {SCHEMA_VERSION}"
                    )

    def close(self) -> None:
        """Close the connection; later calls raise :class:`StorageError`.  Closing twice is harmless."""
        with self._lock, self._read_lock:
            if not self._closed:
                self._closed = True
                self._conn.close()
                self._read_conn.close()

    @property
    def writes(self) -> int:
        """How many write transactions this storage has ended (committed or not): a version.

        A reader that cached something it read can tell whether the database may have changed
        since: the count is bumped after each write transaction ends, so a read taken after a
        write returned always sees a count above the one cached before it (the render caches of
        ``/api/runs`` and ``/api/events`` key on it).  Writes of another process are not counted.
        """
        return self._writes

    def __enter__(self) -> Storage:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @contextmanager
    def _transaction(self, *, write: bool = True) -> Iterator[sqlite3.Connection]:
        """Hold the lock for one transaction: COMMIT if the body returns, ROLLBACK if it raises.

        Writes use BEGIN IMMEDIATE so that they take SQLite's write lock up front instead of
        failing half-way with SQLITE_BUSY; reads use a deferred BEGIN so that several SELECTs see one
        snapshot.  sqlite3 errors (disk full, locked for too long) become :class:`StorageError`.
        """
        with self._lock if write else self._read_lock:
            if self._closed:
                raise StorageError(f"{self.path}: the storage is closed")
            conn = self._conn if write else self._read_conn
            try:
                conn.execute("BEGIN IMMEDIATE" if write else "BEGIN")
                try:
                    yield conn
                except BaseException:
                    # SQLite may already have rolled back by itself (e.g. on SQLITE_FULL); a failed
                    # ROLLBACK must not hide the error that caused it.
                    if conn.in_transaction:
                        with suppress(sqlite3.Error):
                            conn.execute("ROLLBACK")
                    raise
                conn.execute("COMMIT")
            except sqlite3.Error as exc:
                raise StorageError(f"{self.path}: {exc}") from exc
            finally:
                if write:
                    self._writes += 1

    @staticmethod
    def _run_row(conn: sqlite3.Connection, run_id: int) -> sqlite3.Row:
        row: sqlite3.Row | None = conn.execute("SELECT state, columns FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise NotFound(f"run {run_id} does not exist")
        return row

    # ------------------------------------------------------------------ runs

    def create_run(self, kind: str, params: Mapping[str, Any], columns: Sequence[str]) -> int:
        """Start a run in state ``running`` and return its id.

        ``params`` is stored as JSON; ``columns`` are the trace column names, fixed for the run.
        """
        check_text("kind", kind)
        if not isinstance(params, Mapping):
            raise StorageError(f"params: {params!r} is not a mapping")
        params_json = dumps(params, "params")
        columns_json = json.dumps(check_columns(columns))
        with self._transaction() as conn:
            cur = conn.execute(
                "INSERT INTO runs (kind, state, params, columns, created_at) VALUES (?, 'running', ?, ?, ?)",
                (kind, params_json, columns_json, now_iso()),
            )
            run_id = cur.lastrowid
        assert run_id is not None  # an INSERT into a rowid table always sets it
        return run_id

    def append_trace(self, run_id: int, rows: NDArray[Any]) -> None:
        """Store ``rows`` (shape ``(k, n_columns)``) as the run's next chunk, committed on return.

        Zero rows store nothing (the caller's timer may fire before a new sample arrives), but the
        run is still checked.  Raises :class:`NotFound` for an unknown run and
        :class:`StorageError` for a wrong shape or a run that is no longer running.
        """
        check_id("run_id", run_id)
        arr = np.asarray(rows)
        # Refuse complex, strings and objects rather than let astype() truncate or fail obscurely.
        if arr.dtype.kind not in "biuf":
            raise StorageError(f"run {run_id}: rows have dtype {arr.dtype}, expected real numbers (float64)")
        with self._transaction() as conn:
            run = self._run_row(conn, run_id)
            if run["state"] != "running":
                raise StorageError(f"run {run_id} is {run['state']}: traces can only be appended to a running run")
            n_cols = len(json.loads(run["columns"]))
            if arr.ndim != 2 or arr.shape[1] != n_cols:
                raise StorageError(f"run {run_id}: rows must have shape (k, {n_cols}), got {arr.shape}")
            if arr.shape[0] == 0:
                return
            blob = arr.astype(BLOB_DTYPE).tobytes()
            conn.execute(
                "INSERT INTO trace_chunks (run_id, seq, n_rows, data) VALUES "
                "(?, (SELECT COALESCE(MAX(seq) + 1, 0) FROM trace_chunks WHERE run_id = ?), ?, ?)",
                (run_id, run_id, arr.shape[0], blob),
            )

    def finish_run(
        self,
        run_id: int,
        state: RunState,
        metrics: Mapping[str, Any] | None = None,
        message: str | None = None,
    ) -> None:
        """Move a running run to a final ``state``, with its metrics and message, and set ``ended_at``."""
        check_id("run_id", run_id)
        if state not in FINAL_STATES:
            raise StorageError(f"state: {state!r} is not one of {list(FINAL_STATES)}")
        if metrics is not None and not isinstance(metrics, Mapping):
            raise StorageError(f"metrics: {metrics!r} is not a mapping")
        if message is not None:
            check_text("message", message, empty_ok=True)
        metrics_json = dumps_or_null(metrics, "metrics")
        with self._transaction() as conn:
            run = self._run_row(conn, run_id)
            if run["state"] != "running":
                raise StorageError(f"run {run_id} is already {run['state']}: only a running run can be finished")
            conn.execute(
                "UPDATE runs SET state = ?, metrics = ?, message = ?, ended_at = ? WHERE id = ?",
                (state, metrics_json, message, now_iso(), run_id),
            )

    def mark_interrupted(self) -> list[int]:
        """Mark every run still ``running`` as ``interrupted`` and return their ids (ascending).

        Called at start-up: a run that is ``running`` in the file then belongs to a server that
        died.  Its chunks stay; ``ended_at`` is the time of marking, as the real end is unknown.
        """
        with self._transaction() as conn:
            ids = [r[0] for r in conn.execute("SELECT id FROM runs WHERE state = 'running' ORDER BY id")]
            conn.execute(
                "UPDATE runs SET state = 'interrupted', message = ?, ended_at = ? WHERE state = 'running'",
                (INTERRUPTED_MESSAGE, now_iso()),
            )
        return ids

    # ---- moves and ids ------------------------------------------------------------------
    def take_ids(self, kind: str, count: int) -> list[int]:
        """``count`` new ids of ``kind`` (``move``), consecutive, none ever handed out before:
        the high-water mark advances in the transaction that reads it."""
        check_text("kind", kind)
        check_int("count", count, 1, MAX_LIMIT)
        with self._transaction() as conn:
            conn.execute("INSERT OR IGNORE INTO id_marks (kind, last_id) VALUES (?, 0)", (kind,))
            conn.execute("UPDATE id_marks SET last_id = last_id + ? WHERE kind = ?", (count, kind))
            last = int(conn.execute("SELECT last_id FROM id_marks WHERE kind = ?", (kind,)).fetchone()[0])
        return list(range(last - count + 1, last + 1))

    def give_back_ids(self, kind: str, ids: Sequence[int]) -> bool:
        """Return the newest ids of ``kind`` (``ids``, as :meth:`take_ids` gave them) that nobody
        was shown (the loop refused their moves): the mark goes back only if nothing was taken
        since; whether it went back."""
        if not ids:
            return False
        with self._transaction() as conn:
            done = conn.execute(
                "UPDATE id_marks SET last_id = ? WHERE kind = ? AND last_id = ?", (ids[0] - 1, kind, ids[-1])
            ).rowcount
        return bool(done)

    def save_moves(self, records: Sequence[Mapping[str, Any]]) -> None:
        """Write moves' records as they are now (each has ``id`` and ``state``), in one transaction."""
        rows = [
            (check_id("move id", r["id"]), check_text("state", r["state"]), dumps(r, "move"), now_iso())
            for r in records
        ]
        with self._transaction() as conn:
            conn.executemany(
                "INSERT INTO moves (id, state, record, updated_at) VALUES (?, ?, ?, ?) ON CONFLICT (id) DO UPDATE "
                "SET state = excluded.state, record = excluded.record, updated_at = excluded.updated_at",
                rows,
            )

    def get_move(self, move_id: int) -> dict[str, Any] | None:
        """A stored move's record, or None."""
        check_id("move_id", move_id)
        with self._transaction(write=False) as conn:
            row = conn.execute("SELECT record FROM moves WHERE id = ?", (move_id,)).fetchone()
        return None if row is None else dict(json.loads(row[0]))

    def recent_moves(self, limit: int) -> list[dict[str, Any]]:
        """The ``limit`` newest stored moves, newest first."""
        check_int("limit", limit, 1, MAX_LIMIT)
        with self._transaction(write=False) as conn:
            rows = conn.execute("SELECT record FROM moves ORDER BY id DESC LIMIT ?", (limit,)).fetchall()
        return [dict(json.loads(r[0])) for r in rows]

    def end_unfinished_moves(self, finished: Sequence[str], reason: str) -> list[int]:
        """Mark every stored move not in a ``finished`` state as ``aborted`` with ``reason`` (at
        start-up: it belonged to a server that stopped, and a restart never resumes a move)."""
        marks = ", ".join("?" for _ in finished)
        with self._transaction() as conn:
            rows = conn.execute(
                f"SELECT id, record FROM moves WHERE state NOT IN ({marks})", tuple(finished)
            ).fetchall()
            for move_id, text in rows:
                record = {**json.loads(text), "state": "aborted", "reason": reason}
                conn.execute(
                    "UPDATE moves SET state = 'aborted', record = ?, updated_at = ? WHERE id = ?",
                    (dumps(record, "move"), now_iso(), move_id),
                )
        return [int(r[0]) for r in rows]

    def get_run(self, run_id: int) -> dict[str, Any]:
        """The run as a dict (id, kind, state, params, columns, metrics, message, created_at,
        ended_at, n_samples); :class:`NotFound` if there is none."""
        check_id("run_id", run_id)
        with self._transaction(write=False) as conn:
            row = conn.execute(RUN_SELECT + " WHERE r.id = ?", (run_id,)).fetchone()
        if row is None:
            raise NotFound(f"run {run_id} does not exist")
        return run_dict(row)

    def list_runs(
        self,
        *,
        limit: int = 50,
        offset: int = 0,
        kind: str | None = None,
        state: str | None = None,
        before_id: int | None = None,
    ) -> list[dict[str, Any]]:
        """Runs newest first, optionally of one ``kind`` and/or ``state``, as :meth:`get_run` dicts.

        ``before_id``: only runs with a smaller id (the cursor of the next page is the last id of
        this one: pages neither repeat nor skip a run, whatever is created meanwhile).
        """
        check_int("limit", limit, 1, MAX_LIMIT)
        check_int("offset", offset, 0)
        where: list[str] = []
        args: list[Any] = []
        if before_id is not None:
            where.append("r.id < ?")
            args.append(check_int("before_id", before_id, 1))
        if kind is not None:
            where.append("r.kind = ?")
            args.append(check_text("kind", kind))
        if state is not None:
            if state not in RUN_STATES:
                raise StorageError(f"state: {state!r} is not one of {list(RUN_STATES)}")
            where.append("r.state = ?")
            args.append(state)
        sql = RUN_SELECT + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY r.id DESC LIMIT ? OFFSET ?"
        with self._transaction(write=False) as conn:
            rows = conn.execute(sql, (*args, limit, offset)).fetchall()
        return [run_dict(r) for r in rows]

    def trace(self, run_id: int) -> tuple[list[str], FloatArray]:
        """The run's column names and all its rows in append order, shape ``(n, n_columns)``."""
        check_id("run_id", run_id)
        with self._transaction(write=False) as conn:
            run = self._run_row(conn, run_id)
            chunks = conn.execute(
                "SELECT seq, n_rows, data FROM trace_chunks WHERE run_id = ? ORDER BY seq", (run_id,)
            ).fetchall()
        # Decode outside the lock: the recorder must not wait while a long trace is reassembled.
        columns: list[str] = json.loads(run["columns"])
        if not chunks:
            return columns, np.empty((0, len(columns)), dtype=np.float64)
        parts = [decode_chunk(run_id, c["seq"], c["n_rows"], c["data"], len(columns)) for c in chunks]
        # concatenate copies, so the result is writable and owns its memory even for one chunk.
        return columns, np.concatenate(parts, axis=0).astype(np.float64, copy=False)

    def trace_csv(self, run_id: int) -> Iterator[str]:
        """The trace as CSV lines: the header, then one line per row, floats exact to the bit.

        Not a generator itself, so that :class:`NotFound` is raised by the call (before an HTTP
        response has started), not by the first ``next()``.  The lines are produced chunk by chunk,
        taking the lock once per chunk, and cover the chunks that existed at the call: a run still
        recording yields a consistent prefix.
        """
        check_id("run_id", run_id)
        with self._transaction(write=False) as conn:
            run = self._run_row(conn, run_id)
            last_seq: int | None = conn.execute(
                "SELECT MAX(seq) FROM trace_chunks WHERE run_id = ?", (run_id,)
            ).fetchone()[0]
        return self._csv_lines(run_id, json.loads(run["columns"]), last_seq)

    def _csv_lines(self, run_id: int, columns: list[str], last_seq: int | None) -> Iterator[str]:
        yield ",".join(columns) + "\n"
        if last_seq is None:
            return
        seq = -1
        while True:
            with self._transaction(write=False) as conn:
                chunk = conn.execute(
                    "SELECT seq, n_rows, data FROM trace_chunks WHERE run_id = ? AND seq > ? AND seq <= ? "
                    "ORDER BY seq LIMIT 1",
                    (run_id, seq, last_seq),
                ).fetchone()
            if chunk is None:
                return
            seq = chunk["seq"]
            for values in decode_chunk(run_id, seq, chunk["n_rows"], chunk["data"], len(columns)).tolist():
                yield format_row(values)

    # ------------------------------------------------------------------ retention

    def trace_bytes(self) -> int:
        """Bytes of trace data stored (the blobs; SQLite's own overhead is ~1 % on top)."""
        with self._transaction(write=False) as conn:
            total: int | None = conn.execute("SELECT SUM(length(data)) FROM trace_chunks").fetchone()[0]
        return int(total or 0)

    def finished_runs(
        self, *, ended_before: str | None = None, with_trace: bool = False, limit: int = 100
    ) -> list[dict[str, Any]]:
        """Finished runs (any state but ``running``), oldest first: id, kind, state, created_at,
        ended_at and their trace's bytes; only those that ended before the ISO time ``ended_before``
        when given, only those with a trace if ``with_trace``."""
        check_int("limit", limit, 1, MAX_LIMIT)
        sql = (
            "SELECT r.id, r.kind, r.state, r.created_at, r.ended_at, "
            "(SELECT COALESCE(SUM(length(c.data)), 0) FROM trace_chunks AS c WHERE c.run_id = r.id) AS bytes "
            "FROM runs AS r WHERE r.state != 'running'"
        )
        args: list[Any] = []
        if ended_before is not None:
            sql += " AND r.ended_at < ?"
            args.append(check_text("ended_before", ended_before))
        if with_trace:
            sql += " AND EXISTS (SELECT 1 FROM trace_chunks AS c WHERE c.run_id = r.id)"
        with self._transaction(write=False) as conn:
            rows = conn.execute(sql + " ORDER BY r.id LIMIT ?", (*args, limit)).fetchall()
        return [dict(row) for row in rows]

    def delete_run(self, run_id: int, reason: str, *, actor: str = "retention") -> dict[str, Any] | None:
        """Delete a finished run with its trace, and write the audit event saying which, why and how
        much, in one transaction (no deletion without its entry).  A run that is ``running`` (or
        gone) is left alone and None returned: the check and the delete are one statement."""
        check_id("run_id", run_id)
        check_text("reason", reason)
        with self._transaction() as conn:
            run = conn.execute(
                "SELECT id, kind, state, created_at, ended_at FROM runs WHERE id = ? AND state != 'running'", (run_id,)
            ).fetchone()
            if run is None:
                return None
            chunks, rows, size = conn.execute(
                "SELECT COUNT(*), COALESCE(SUM(n_rows), 0), COALESCE(SUM(length(data)), 0) FROM trace_chunks "
                "WHERE run_id = ?",
                (run_id,),
            ).fetchone()
            conn.execute("DELETE FROM trace_chunks WHERE run_id = ?", (run_id,))
            conn.execute("DELETE FROM runs WHERE id = ? AND state != 'running'", (run_id,))
            detail = {
                "run_id": run_id,
                "kind": run["kind"],
                "state": run["state"],
                "created_at": run["created_at"],
                "ended_at": run["ended_at"],
                "reason": reason,
                "trace_chunks": chunks,
                "trace_rows": rows,
                "trace_bytes": size,
            }
            conn.execute(
                "INSERT INTO events (ts, kind, message, actor, detail) VALUES (?, 'retention', ?, ?, ?)",
                (
                    now_iso(),
                    f"run {run_id} ({run['kind']}, {run['state']}) deleted: {reason}; {size} bytes, {rows} trace rows",
                    actor,
                    dumps(detail, "detail"),
                ),
            )
        return detail

    def reclaim(self, max_pages: int = 2560) -> int:
        """Give up to ``max_pages`` free pages back to the filesystem (incremental vacuum; 2560
        pages of 4 kB, ~10 MB, hold the write lock ~50 ms); returns how many went.  Nothing in a
        file without ``auto_vacuum=INCREMENTAL``."""
        check_int("max_pages", max_pages, 1)
        with self._lock:
            if self._closed:
                raise StorageError(f"{self.path}: the storage is closed")
            try:
                before = int(self._conn.execute("PRAGMA freelist_count").fetchone()[0])
                # executescript, not execute: the pragma frees one page per step, and execute()
                # steps a statement that returns no rows only once.
                self._conn.executescript(f"PRAGMA incremental_vacuum({int(max_pages)});")
                after = int(self._conn.execute("PRAGMA freelist_count").fetchone()[0])
            except sqlite3.Error as exc:
                raise StorageError(f"{self.path}: {exc}") from exc
        return before - after

    def space(self) -> dict[str, Any]:
        """The file's size, its free pages and its auto_vacuum mode (the WAL file not counted)."""
        with self._transaction(write=False) as conn:
            page_size = int(conn.execute("PRAGMA page_size").fetchone()[0])
            pages = int(conn.execute("PRAGMA page_count").fetchone()[0])
            free = int(conn.execute("PRAGMA freelist_count").fetchone()[0])
            mode = int(conn.execute("PRAGMA auto_vacuum").fetchone()[0])
        return {
            "file_bytes": page_size * pages,
            "free_bytes": page_size * free,
            "auto_vacuum": {0: "none", 1: "full", 2: "incremental"}.get(mode, str(mode)),
        }

    # ------------------------------------------------------------------ events

    def add_event(
        self,
        kind: str,
        message: str,
        *,
        actor: str | None = None,
        before: Any = None,
        after: Any = None,
        detail: Any = None,
        run_id: int | None = None,
    ) -> int:
        """Append an audit event and return its id; ``before``/``after``/``detail`` are stored as JSON."""
        check_text("kind", kind)
        check_text("message", message, empty_ok=True)
        if actor is not None:
            check_text("actor", actor, empty_ok=True)
        if run_id is not None:
            check_id("run_id", run_id)
        values = (dumps_or_null(before, "before"), dumps_or_null(after, "after"), dumps_or_null(detail, "detail"))
        with self._transaction() as conn:
            if run_id is not None:
                # Checked here rather than left to the foreign key, to raise NotFound, not IntegrityError.
                self._run_row(conn, run_id)
            cur = conn.execute(
                "INSERT INTO events (ts, kind, message, actor, before, after, detail, run_id) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (now_iso(), kind, message, actor, *values, run_id),
            )
            event_id = cur.lastrowid
        assert event_id is not None
        return event_id

    def list_events(
        self,
        *,
        since_id: int = 0,
        limit: int = 200,
        kind: str | None = None,
        before_id: int | None = None,
        newest_first: bool = False,
    ) -> list[dict[str, Any]]:
        """Events with ``id > since_id`` in ascending id order (the order they were written): the
        oldest ``limit`` of them, or with ``before_id`` the newest ``limit`` with ``id < before_id``
        (paging back from the newest: the next page's ``before_id`` is this page's first id).

        ``newest_first``: the newest ``limit`` (below ``before_id`` if given), newest first: what
        someone asking "what just happened" reads (the next page's ``before_id`` is its last id)."""
        check_int("since_id", since_id, 0)
        check_int("limit", limit, 1, MAX_LIMIT)
        sql = "SELECT * FROM events WHERE id > ?"
        args: list[Any] = [since_id]
        if before_id is not None:
            sql += " AND id < ?"
            args.append(check_int("before_id", before_id, 1))
        if kind is not None:
            sql += " AND kind = ?"
            args.append(check_text("kind", kind))
        order = "id" if before_id is None and not newest_first else "id DESC"
        with self._transaction(write=False) as conn:
            rows = conn.execute(sql + f" ORDER BY {order} LIMIT ?", (*args, limit)).fetchall()
        if before_id is not None and not newest_first:
            rows.reverse()
        return [event_dict(r) for r in rows]
