"""Offline batch simulations started over REST, run in a worker process.

The worker is a separate, lower-priority process, so neither the live loop (its own process)
nor the API's event loop is touched by the numpy work.  It reports progress through a queue;
the result (one metrics summary per controller, on the same trials) is stored as a run of kind
``experiment`` so it survives a restart.  One experiment runs at a time.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.service.offline import OfflineJob, OfflineRunner
from server.service.storage import Storage


def _worker(config_path: str, controllers: list[str], trials: int, seed: int, out: Any) -> None:
    """The worker process: simulate each controller on the same draws, report progress."""
    with contextlib.suppress(OSError):
        os.nice(10)  # yield the CPU to the loop process and the API
    try:
        from arcsync_core.simulate import simulate
        from server.config.building import build

        _, scenario, ctrls = build(config_path)
        results: dict[str, Any] = {}
        n = len(controllers)
        for i, kind in enumerate(controllers):

            def tick(fraction: float, i: int = i) -> None:
                out.put(("progress", (i + fraction) / n))

            result = simulate(scenario, ctrls[kind], trials, seed, record_trials=0, progress=tick)
            summary = result.metrics.summary()
            summary["success"] = result.success
            results[kind] = summary
        out.put(("done", results))
    except Exception as exc:  # reported to the client; the worker has no one else to tell
        out.put(("failed", f"{type(exc).__name__}: {exc}"))


@dataclass(kw_only=True)
class Experiment(OfflineJob):
    """One experiment as the API reports it: its controllers compared on the same trials."""

    controllers: list[str]
    trials: int
    seed: int

    def params(self) -> dict[str, Any]:
        return {"controllers": self.controllers, "trials": self.trials, "seed": self.seed}

    def public(self) -> dict[str, Any]:
        out = super().public()
        if self.results:
            keys = (
                "max_tracking_error_mm",
                "max_sync_error_mm",
                "rms_tracking_error_mm",
                "rms_sync_error_mm",
                "peak_command_v",
                "saturation_fraction",
                "estimates_in_bounds",
            )
            out["comparison"] = {k: {c: self.results[c].get(k) for c in self.results} for k in keys}
        return out


def _restore(run_id: int, params: dict[str, Any]) -> Experiment:
    return Experiment(run_id, controllers=params["controllers"], trials=params["trials"], seed=params["seed"])


class ExperimentRunner(OfflineRunner[Experiment]):
    """Starts experiments in worker processes and follows them (:class:`OfflineRunner`)."""

    def __init__(self, config_path: Path, storage: Storage) -> None:
        super().__init__(storage, "experiment", "experiments", "experiment", _restore)
        self.config_path = config_path

    def start_experiment(self, controllers: list[str], trials: int, seed: int) -> Experiment:
        """Start one; refused (409) while another runs."""
        return self.start(
            {"controllers": controllers, "trials": trials, "seed": seed},
            lambda run_id: Experiment(run_id, controllers=controllers, trials=trials, seed=seed),
            _worker,
            (str(self.config_path), controllers, trials, seed),
        )
