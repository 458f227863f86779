"""Tuning campaigns started over REST (``POST /api/tuning``), run offline in a worker process.

The worker is a process of its own at a lower priority (``nice``), like an experiment's, so that
neither the live loop (its own process) nor the API's event loop shares its CPU time on an equal
footing; inside it the campaign runs exactly as ``arcsync tune`` runs it, on a local Dask cluster
of ``workers`` processes.  It reports progress through a queue; the result (the best point, the
held-out table, the Pareto figure) is stored as a run of kind ``tuning`` so it survives a restart,
and every evaluation is in ``<data_dir>/tuning.sqlite3``.  One campaign runs at a time; the live
machine is never touched (applying a point goes through the gains API, validated and audited).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.storage import Storage

STOP_TIMEOUT_S = 10.0


def _worker(
    config_path: str, space_path: str, budget: int, trials: int, seed: int, workers: int, data_dir: str, out: Any
) -> None:
    """The worker process: the campaign, its progress and its summary on ``out``."""
    with contextlib.suppress(OSError):
        os.nice(10)  # the loop process and the API come first
    # terminate() from the service: unwind, so that the local cluster's processes are shut down too.
    signal.signal(signal.SIGTERM, lambda _signum, _frame: sys.exit(1))
    try:
        from server.tuning.campaign import CampaignRequest, run_campaign
        from server.tuning.cluster import dask_client, describe
        from server.tuning.space import load_space
        from server.tuning.store import TuningStore

        space = load_space(space_path, config_path)
        folder = Path(data_dir)
        request = CampaignRequest(Path(config_path), space, budget, trials, seed, figure_dir=folder / "tuning")
        store = TuningStore(folder / "tuning.sqlite3")
        try:
            with dask_client(workers, None) as client:
                summary = run_campaign(
                    client, request, store, describe(workers, None), lambda done, n: out.put(("progress", done / n))
                )
        finally:
            store.close()
        out.put(("done", summary))
    except Exception as exc:  # reported to the client; the worker has no one else to tell
        out.put(("failed", f"{type(exc).__name__}: {exc}"))


@dataclass
class Tuning:
    """One campaign as the API reports it."""

    id: int
    space: str
    budget: int
    trials: int
    seed: int
    workers: int
    state: str = "running"
    progress: float = 0.0
    created_at: float = field(default_factory=time.time)
    ended_at: float | None = None
    results: dict[str, Any] | None = None
    message: str | None = None

    def public(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "id": self.id,
            "state": self.state,
            "progress": round(self.progress, 4),
            "space": self.space,
            "budget": self.budget,
            "trials": self.trials,
            "seed": self.seed,
            "workers": self.workers,
            "created_at": self.created_at,
            "ended_at": self.ended_at,
            "message": self.message,
            "results": self.results,
        }
        return out


class TuningRunner:
    """Starts campaigns in worker processes and follows them."""

    def __init__(self, config_path: Path, data_dir: Path, storage: Storage) -> None:
        self.config_path = config_path
        self.data_dir = data_dir
        self.storage = storage
        self.lock = threading.Lock()
        self._starting = threading.Lock()
        self.campaigns: dict[int, Tuning] = {}
        self._procs: dict[int, Any] = {}
        self._ctx = mp.get_context("spawn")

    def running(self) -> int | None:
        with self.lock:
            return next((t.id for t in self.campaigns.values() if t.state == "running"), None)

    def start(self, space_path: Path, budget: int, trials: int, seed: int, workers: int) -> Tuning:
        """Start one; refused (409) while another runs (checked and registered under one lock)."""
        params = {"space": space_path.name, "budget": budget, "trials": trials, "seed": seed, "workers": workers}
        with self._starting:
            running = self.running()
            if running is not None:
                raise ServiceError(
                    Reason.CONFLICT, f"tuning: campaign {running} is already running (one at a time); wait for it"
                )
            run_id = self.storage.create_run("tuning", params, ["none"])
            tuning = Tuning(run_id, space_path.name, budget, trials, seed, workers)
            with self.lock:
                self.campaigns[run_id] = tuning
        queue = self._ctx.Queue()
        # Not a daemon: the worker starts the Dask cluster's processes, which a daemon may not.
        # close() ends it with the service instead.
        proc = self._ctx.Process(
            target=_worker,
            args=(str(self.config_path), str(space_path), budget, trials, seed, workers, str(self.data_dir), queue),
            name=f"arcsync-tuning-{run_id}",
        )
        try:
            proc.start()
        except Exception as exc:
            with self.lock:
                tuning.state, tuning.message, tuning.ended_at = (
                    "failed",
                    f"the worker did not start: {exc}",
                    time.time(),
                )
            self.storage.finish_run(run_id, "failed", None, tuning.message)
            raise
        with self.lock:
            self._procs[run_id] = proc
        threading.Thread(target=self._follow, args=(tuning, proc, queue), daemon=True).start()
        return tuning

    def _follow(self, tuning: Tuning, proc: Any, queue: Any) -> None:
        while True:
            try:
                kind, value = queue.get(timeout=1.0)
            except Exception:
                if not proc.is_alive():
                    kind, value = "failed", f"the worker exited (code {proc.exitcode})"
                else:
                    continue
            with self.lock:
                if kind == "progress":
                    tuning.progress = float(value)
                    continue
                tuning.ended_at = time.time()
                if kind == "done":
                    tuning.state, tuning.progress, tuning.results = "done", 1.0, value
                else:
                    tuning.state, tuning.message = "failed", str(value)
            self.storage.finish_run(
                tuning.id,
                "done" if kind == "done" else "failed",
                {"results": tuning.results} if tuning.results else None,
                tuning.message,
            )
            proc.join(STOP_TIMEOUT_S)
            with self.lock:
                self._procs.pop(tuning.id, None)
            return

    def get(self, tuning_id: int) -> Tuning | None:
        with self.lock:
            found = self.campaigns.get(tuning_id)
        if found is not None:
            return found
        with contextlib.suppress(Exception):
            run = self.storage.get_run(tuning_id)
            if run["kind"] == "tuning":
                p = run["params"]
                return Tuning(
                    tuning_id,
                    p["space"],
                    p["budget"],
                    p["trials"],
                    p["seed"],
                    p["workers"],
                    state=run["state"],
                    progress=1.0 if run["state"] == "done" else 0.0,
                    results=(run["metrics"] or {}).get("results"),
                    message=run["message"],
                )
        return None

    def close(self) -> None:
        """End a running campaign's worker (and with it its cluster) when the service stops."""
        with self.lock:
            procs = list(self._procs.values())
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
            proc.join(STOP_TIMEOUT_S)
            if proc.is_alive():
                proc.kill()
