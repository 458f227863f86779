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
import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.service.offline import OfflineJob, OfflineRunner
from server.service.storage import Storage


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


@dataclass(kw_only=True)
class Tuning(OfflineJob):
    """One campaign as the API reports it."""

    space: str
    budget: int
    trials: int
    seed: int
    workers: int

    def params(self) -> dict[str, Any]:
        return {
            "space": self.space,
            "budget": self.budget,
            "trials": self.trials,
            "seed": self.seed,
            "workers": self.workers,
        }


def _restore(run_id: int, params: dict[str, Any]) -> Tuning:
    return Tuning(
        run_id,
        space=params["space"],
        budget=params["budget"],
        trials=params["trials"],
        seed=params["seed"],
        workers=params["workers"],
    )


class TuningRunner(OfflineRunner[Tuning]):
    """Starts campaigns in worker processes and follows them (:class:`OfflineRunner`)."""

    def __init__(self, config_path: Path, data_dir: Path, storage: Storage) -> None:
        super().__init__(storage, "tuning", "tuning", "campaign", _restore)
        self.config_path = config_path
        self.data_dir = data_dir

    def start_campaign(self, space_path: Path, budget: int, trials: int, seed: int, workers: int) -> Tuning:
        """Start one; refused (409) while another runs.  Not a daemon: the worker starts the Dask
        cluster's processes, which a daemon may not; :meth:`close` ends it with the service."""
        params: dict[str, Any] = {
            "space": space_path.name,
            "budget": budget,
            "trials": trials,
            "seed": seed,
            "workers": workers,
        }
        return self.start(
            params,
            lambda run_id: _restore(run_id, params),
            _worker,
            (str(self.config_path), str(space_path), budget, trials, seed, workers, str(self.data_dir)),
            daemon=False,
        )
