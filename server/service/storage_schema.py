"""What :mod:`server.service.storage` stores and how: the schema, the run states, strict JSON, checks.

The SQL schema (runs, trace chunks, events), the states a run can be in, the strict JSON codec of
the JSON columns (NaN, infinity and non-string keys refused, naming the offending key), the
argument checks every public :class:`~server.service.storage.Storage` method applies, and the
decoding of rows and trace chunks.  No connection lives here.
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from typing import Any, Final, Literal, get_args

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ArcsyncError

RunState = Literal["running", "done", "aborted", "failed", "interrupted"]
RUN_STATES: Final[tuple[str, ...]] = get_args(RunState)
FINAL_STATES: Final[tuple[str, ...]] = tuple(s for s in RUN_STATES if s != "running")

SCHEMA_VERSION: Final = 2
MAX_LIMIT: Final = 10_000
INTERRUPTED_MESSAGE: Final = "server stopped during the run"

# Little-endian float64 regardless of the host, so a database file copied between machines reads
# back the same numbers.
BLOB_DTYPE: Final = np.dtype("<f8")

FloatArray = NDArray[np.float64]

STATE_LIST: Final = ", ".join(f"'{s}'" for s in RUN_STATES)

# One statement per item: executescript() would COMMIT first, and the schema must be created inside
# the same transaction that checked it was missing (two processes may start at once).
SCHEMA: Final[tuple[str, ...]] = (
    "CREATE TABLE schema_version (version INTEGER NOT NULL)",
    # AUTOINCREMENT so that an id is never reused after a delete: clients poll and link by id.
    f"""CREATE TABLE runs (
        id         INTEGER PRIMARY KEY AUTOINCREMENT,
        kind       TEXT NOT NULL,
        state      TEXT NOT NULL CHECK (state IN ({STATE_LIST})),
        params     TEXT NOT NULL,
        columns    TEXT NOT NULL,
        metrics    TEXT,
        message    TEXT,
        created_at TEXT NOT NULL,
        ended_at   TEXT
    )""",
    "CREATE INDEX runs_by_kind ON runs (kind, id)",
    "CREATE INDEX runs_by_state ON runs (state, id)",
    # A rowid table (not WITHOUT ROWID): chunks are tens of kB and SQLite advises rowid tables for
    # large rows.  The UNIQUE constraint doubles as the index that trace reads and n_samples use.
    """CREATE TABLE trace_chunks (
        id     INTEGER PRIMARY KEY,
        run_id INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
        seq    INTEGER NOT NULL,
        n_rows INTEGER NOT NULL CHECK (n_rows > 0),
        data   BLOB NOT NULL,
        UNIQUE (run_id, seq)
    )""",
    """CREATE TABLE events (
        id      INTEGER PRIMARY KEY AUTOINCREMENT,
        ts      TEXT NOT NULL,
        kind    TEXT NOT NULL,
        message TEXT NOT NULL,
        actor   TEXT,
        before  TEXT,
        after   TEXT,
        detail  TEXT,
        run_id  INTEGER REFERENCES runs (id) ON DELETE SET NULL
    )""",
    "CREATE INDEX events_by_kind ON events (kind, id)",
    "CREATE INDEX events_by_run ON events (run_id)",
    f"INSERT INTO schema_version (version) VALUES ({SCHEMA_VERSION})",
)

MOVES_SCHEMA: Final[tuple[str, ...]] = (
    # Every move of every start, its record as GET /api/moves/{id} shows it (JSON).
    """CREATE TABLE moves (
        id         INTEGER PRIMARY KEY,
        state      TEXT NOT NULL,
        record     TEXT NOT NULL,
        updated_at TEXT NOT NULL
    )""",
    # The last id handed out, per kind of record whose ids are not a table's AUTOINCREMENT: taken
    # in the transaction that advances it, so no id is handed out twice, across restarts too.
    "CREATE TABLE id_marks (kind TEXT PRIMARY KEY, last_id INTEGER NOT NULL)",
    # Moves before version 2 were known only by their runs: their ids are not handed out again.
    """INSERT INTO id_marks (kind, last_id)
       SELECT 'move', COALESCE(MAX(CAST(json_extract(params, '$.move_id') AS INTEGER)), 0) FROM runs""",
)
"""Version 2's tables: created with a new database, and added to a version-1 one (:data:`MIGRATIONS`)."""

MIGRATIONS: Final[dict[int, tuple[str, ...]]] = {
    1: (*MOVES_SCHEMA, "UPDATE schema_version SET version = 2"),
}
"""From a version to the next: the statements, run in the transaction that checked the version."""

RUN_SELECT: Final = """
SELECT r.id, r.kind, r.state, r.params, r.columns, r.metrics, r.message, r.created_at, r.ended_at,
       (SELECT COALESCE(SUM(c.n_rows), 0) FROM trace_chunks AS c WHERE c.run_id = r.id) AS n_samples
FROM runs AS r
"""


class StorageError(ArcsyncError):
    """The storage refused an operation: a bad argument, a run in the wrong state, a broken file."""


class NotFound(StorageError):
    """The run (or other record) asked for does not exist."""


def now_iso() -> str:
    """The wall clock as UTC ISO-8601 with milliseconds, e.g. ``2025-01-31T12:00:00.123+00:00``."""
    return datetime.fromtimestamp(time.time(), tz=UTC).isoformat(timespec="milliseconds")


def plain(value: Any, where: str) -> Any:
    """``value`` as plain JSON-able Python, refusing NaN/inf and non-string keys, naming ``where``.

    numpy scalars and arrays are accepted and turned into Python numbers and lists, since metrics
    are often computed with numpy and ``json`` refuses ``np.float64`` keys and ``np.int64`` values.
    """
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise StorageError(f"{where}: {value!r} is not a finite number (JSON has no NaN or infinity)")
        return value
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise StorageError(f"{where}: key {key!r} is not a string")
            out[key] = plain(item, f"{where}.{key}" if where else key)
        return out
    if isinstance(value, (list, tuple)):
        return [plain(item, f"{where}[{i}]") for i, item in enumerate(value)]
    raise StorageError(f"{where}: {type(value).__name__} {value!r} cannot be stored as JSON")


def dumps(value: Any, where: str) -> str:
    """Strict JSON text of ``value`` (see :func:`plain`); ``allow_nan=False`` is a second guard."""
    return json.dumps(plain(value, where), allow_nan=False, separators=(",", ":"))


def dumps_or_null(value: Any, where: str) -> str | None:
    """Like :func:`dumps`, but ``None`` stays SQL NULL rather than the JSON text ``null``."""
    return None if value is None else dumps(value, where)


def loads_or_none(text: str | None) -> Any:
    return None if text is None else json.loads(text)


def check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    # bool is an int subclass; ``limit=True`` is a caller bug, not a limit of 1.
    if isinstance(value, bool) or not isinstance(value, int):
        raise StorageError(f"{name}: {value!r} is not an integer")
    if value < low or (high is not None and value > high):
        bound = f">= {low}" if high is None else f"in {low}..{high}"
        raise StorageError(f"{name}: {value} is not {bound}")
    return value


def check_id(name: str, value: Any) -> int:
    """An integer id; its existence is the query's business (a missing one is NotFound)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise StorageError(f"{name}: {value!r} is not an integer id")
    return value


def check_text(name: str, value: Any, *, empty_ok: bool = False) -> str:
    if not isinstance(value, str):
        raise StorageError(f"{name}: {value!r} is not a string")
    if not empty_ok and not value:
        raise StorageError(f"{name}: must not be empty")
    return value


def check_columns(columns: Any) -> list[str]:
    """The trace column names: a non-empty sequence of distinct, CSV-safe, non-empty strings."""
    # A str is itself a Sequence[str]; "xyz" would silently become three columns.
    if isinstance(columns, str) or not isinstance(columns, Sequence):
        raise StorageError(f"columns: {columns!r} is not a sequence of names")
    names = list(columns)
    if not names:
        raise StorageError("columns: at least one column is needed")
    for i, name in enumerate(names):
        check_text(f"columns[{i}]", name)
        # The CSV header is written without quoting, so refuse what would need it.
        if any(c in name for c in ',"\r\n'):
            raise StorageError(f"columns[{i}]: {name!r} contains a comma, quote or line break")
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if names.count(n) > 1})
        raise StorageError(f"columns: duplicate names {dupes}")
    return names


def run_dict(row: sqlite3.Row) -> dict[str, Any]:
    return {
        "id": row["id"],
        "kind": row["kind"],
        "state": row["state"],
        "params": json.loads(row["params"]),
        "columns": json.loads(row["columns"]),
        "metrics": loads_or_none(row["metrics"]),
        "message": row["message"],
        "created_at": row["created_at"],
        "ended_at": row["ended_at"],
        "n_samples": row["n_samples"],
    }


def event_dict(row: sqlite3.Row) -> dict[str, Any]:
    return {
        "id": row["id"],
        "ts": row["ts"],
        "kind": row["kind"],
        "message": row["message"],
        "actor": row["actor"],
        "before": loads_or_none(row["before"]),
        "after": loads_or_none(row["after"]),
        "detail": loads_or_none(row["detail"]),
        "run_id": row["run_id"],
    }


def decode_chunk(run_id: int, seq: int, n_rows: int, data: bytes, n_cols: int) -> NDArray[Any]:
    """One stored chunk as a read-only ``(n_rows, n_cols)`` little-endian view, checking the blob size."""
    if len(data) != n_rows * n_cols * BLOB_DTYPE.itemsize:
        raise StorageError(
            f"run {run_id} chunk {seq}: blob of {len(data)} bytes does not hold {n_rows} x {n_cols} float64"
        )
    return np.frombuffer(data, dtype=BLOB_DTYPE).reshape(n_rows, n_cols)


def format_row(values: list[float]) -> str:
    # repr() of a Python float is the shortest text that parses back to the same double
    # (0.1 -> '0.1', -0.0 -> '-0.0', 1e-300 -> '1e-300'), so the CSV loses nothing.
    return ",".join(map(repr, values)) + "\n"
