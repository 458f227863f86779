"""A campaign's record in SQLite: the campaign, and every evaluation exactly once.

``evaluations`` is keyed on (campaign, index): the client writes a result when it arrives, and a
second copy of the same candidate (a task Dask re-ran after losing the worker that held its first
result) is ignored rather than recorded twice.  One connection per store, used from the thread
that made it (the campaign's client loop).
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path
from typing import Any

SCHEMA = """
CREATE TABLE IF NOT EXISTS campaigns (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    created_s REAL NOT NULL,
    config TEXT NOT NULL,
    space TEXT NOT NULL,
    seed INTEGER NOT NULL,
    budget INTEGER NOT NULL,
    trials INTEGER NOT NULL,
    cluster TEXT NOT NULL,
    state TEXT NOT NULL,
    best_index INTEGER,
    best_value REAL,
    result TEXT
);
CREATE TABLE IF NOT EXISTS evaluations (
    campaign_id INTEGER NOT NULL REFERENCES campaigns(id),
    idx INTEGER NOT NULL,
    point TEXT NOT NULL,
    value REAL NOT NULL,
    tracking_mm REAL,
    sync_mm REAL,
    families TEXT NOT NULL,
    worker TEXT NOT NULL,
    recorded_s REAL NOT NULL,
    PRIMARY KEY (campaign_id, idx)
);
"""


def _num(x: float) -> float | None:
    """SQLite has no NaN: a missing figure is NULL."""
    return None if x != x else x


class TuningStore:
    """The campaigns and evaluations in ``path`` (created with its folder if absent)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, timeout=30.0)
        self._db.executescript(SCHEMA)
        self._db.commit()

    def close(self) -> None:
        self._db.close()

    def create(self, config: str, space: str, seed: int, budget: int, trials: int, cluster: str) -> int:
        cur = self._db.execute(
            "INSERT INTO campaigns (created_s, config, space, seed, budget, trials, cluster, state) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, 'running')",
            (time.time(), config, space, seed, budget, trials, cluster),
        )
        self._db.commit()
        assert cur.lastrowid is not None
        return cur.lastrowid

    def record(self, result: dict[str, Any]) -> bool:
        """Record one evaluation; False (and nothing written) when this candidate is already recorded."""
        cur = self._db.execute(
            "INSERT OR IGNORE INTO evaluations (campaign_id, idx, point, value, tracking_mm, sync_mm, families, "
            "worker, recorded_s) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                result["campaign_id"],
                result["index"],
                json.dumps(result["point"]),
                result["value"],
                _num(result["tracking_mm"]),
                _num(result["sync_mm"]),
                json.dumps(result["families"]),
                result["worker"],
                time.time(),
            ),
        )
        self._db.commit()
        return cur.rowcount == 1

    def finish(
        self, campaign_id: int, state: str, best_index: int | None, best_value: float | None, result: Any
    ) -> None:
        self._db.execute(
            "UPDATE campaigns SET state = ?, best_index = ?, best_value = ?, result = ? WHERE id = ?",
            (state, best_index, best_value, json.dumps(result), campaign_id),
        )
        self._db.commit()

    def evaluations(self, campaign_id: int) -> list[dict[str, Any]]:
        """Every recorded evaluation of the campaign, by index."""
        rows = self._db.execute(
            "SELECT idx, point, value, tracking_mm, sync_mm, families, worker FROM evaluations "
            "WHERE campaign_id = ? ORDER BY idx",
            (campaign_id,),
        ).fetchall()
        return [
            {
                "index": r[0],
                "point": json.loads(r[1]),
                "value": r[2],
                "tracking_mm": float("nan") if r[3] is None else r[3],
                "sync_mm": float("nan") if r[4] is None else r[4],
                "families": json.loads(r[5]),
                "worker": r[6],
            }
            for r in rows
        ]

    def campaign(self, campaign_id: int) -> dict[str, Any] | None:
        row = self._db.execute(
            "SELECT id, created_s, config, space, seed, budget, trials, cluster, state, best_index, best_value, "
            "result FROM campaigns WHERE id = ?",
            (campaign_id,),
        ).fetchone()
        if row is None:
            return None
        keys = ("id", "created_s", "config", "space", "seed", "budget", "trials", "cluster", "state")
        out: dict[str, Any] = dict(zip(keys, row[:9], strict=True))
        out["best_index"], out["best_value"] = row[9], row[10]
        out["result"] = None if row[11] is None else json.loads(row[11])
        out["evaluated"] = self._db.execute(
            "SELECT COUNT(*) FROM evaluations WHERE campaign_id = ?", (campaign_id,)
        ).fetchone()[0]
        return out
