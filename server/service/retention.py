"""Storage limits: trace retention by age and total size, and the free-disk check.

Traces take ~390 KB per second of motion (~1.4 GB an hour), so without a limit a token holder,
or a program left running, fills the disk.  :func:`enforce` deletes whole finished runs, oldest
first, until no run is older than ``retention_days`` and the traces total at most
``max_trace_mb``; a run that is ``running`` is never touched (the storage refuses it in the same
statement that deletes).  Each deletion writes its audit event (which run, why, how many bytes
and rows) in the deleting transaction.  The service enforces it at start and every
``enforce_interval_s``, and refuses to start a move while the data directory's filesystem has
less than ``min_free_disk_mb`` free (:func:`disk_check`).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from server.service.storage import Storage

MB = 1_000_000
"""Bytes in a megabyte (the unit of the ``storage`` section's sizes)."""

RECLAIM_PAGES_PER_STEP = 2560
"""Free pages handed back to the filesystem per step after deletions (~10 MB, ~50 ms of write lock
measured): in steps, so the recorder's 0.1 s appends never wait long."""


@dataclass(frozen=True)
class RetentionPolicy:
    """The ``storage`` section: how long and how much trace to keep, and the free-disk floor."""

    retention_days: float
    max_trace_mb: float
    min_free_disk_mb: float


def enforce(storage: Storage, policy: RetentionPolicy, now: datetime | None = None) -> list[dict[str, Any]]:
    """Delete finished runs past ``retention_days``, then the oldest finished ones while the traces
    exceed ``max_trace_mb``; returns what was deleted (each as its audit event's detail), and gives
    the freed pages back to the filesystem."""
    now = now or datetime.now(tz=UTC)
    deleted: list[dict[str, Any]] = []
    cutoff = (now - timedelta(days=policy.retention_days)).isoformat(timespec="milliseconds")
    while True:
        old = storage.finished_runs(ended_before=cutoff, limit=100)
        gone = [
            d
            for d in (
                storage.delete_run(
                    r["id"],
                    f"older than storage.retention_days = {policy.retention_days:g} days (ended {r['ended_at']})",
                )
                for r in old
            )
            if d is not None
        ]
        deleted += gone
        if len(old) < 100 or not gone:
            break
    bound = policy.max_trace_mb * MB
    total = storage.trace_bytes()
    while total > bound:
        candidates = storage.finished_runs(with_trace=True, limit=100)
        if not candidates:
            break  # only running runs hold traces: they are never cut
        progressed = False
        for run in candidates:
            if total <= bound:
                break
            detail = storage.delete_run(
                run["id"],
                f"traces total {total / MB:.1f} MB, above storage.max_trace_mb = "
                f"{policy.max_trace_mb:g} MB; oldest finished runs go first",
            )
            if detail is not None:
                deleted.append(detail)
                total -= int(detail["trace_bytes"])
                progressed = True
        if not progressed:
            break
    if deleted:
        while storage.reclaim(RECLAIM_PAGES_PER_STEP) >= RECLAIM_PAGES_PER_STEP:
            pass
    return deleted


def free_disk_mb(path: Path) -> float:
    """Free space [MB] on the filesystem holding ``path``, for an unprivileged writer."""
    return shutil.disk_usage(path).free / MB


def disk_check(path: Path, policy: RetentionPolicy) -> str | None:
    """None while ``path``'s filesystem has at least ``min_free_disk_mb`` free, else why not."""
    free_mb = free_disk_mb(path)
    if free_mb >= policy.min_free_disk_mb:
        return None
    return (
        f"storage: {free_mb:.0f} MB free on the data directory's filesystem ({path}), under "
        f"storage.min_free_disk_mb = {policy.min_free_disk_mb:g} MB; moves are refused until space is freed"
    )
