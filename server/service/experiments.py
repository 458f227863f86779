"""Offline batch simulations started over REST, run in a worker process.

The worker is a separate, lower-priority process, so neither the live loop (its own process)
nor the API's event loop is touched by the numpy work.  It reports progress through a queue;
the result (one metrics summary per controller, on the same trials) is stored as a run of kind
``experiment`` so it survives a restart.  One experiment runs at a time.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.storage import Storage


def _worker(config_path: str, controllers: list[str], trials: int, seed: int, out: Any) -> None:
    """The worker process: simulate each controller on the same draws, report progress."""
    with contextlib.suppress(OSError):
        os.nice(10)  # yield the CPU to the loop process and the API
    try:
        from arcsync_core.simulate import simulate
        from server.config import build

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


@dataclass
class Experiment:
    """One experiment as the API reports it."""

    id: int
    controllers: list[str]
    trials: int
    seed: int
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
            "controllers": self.controllers,
            "trials": self.trials,
            "seed": self.seed,
            "created_at": self.created_at,
            "ended_at": self.ended_at,
            "message": self.message,
            "results": self.results,
        }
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


class ExperimentRunner:
    """Starts experiments in worker processes and follows them."""

    def __init__(self, config_path: Path, storage: Storage) -> None:
        self.config_path = config_path
        self.storage = storage
        self.lock = threading.Lock()
        self._starting = threading.Lock()
        self.experiments: dict[int, Experiment] = {}
        self._ctx = mp.get_context("spawn")

    def busy(self) -> bool:
        return self.running() is not None

    def running(self) -> int | None:
        """The id of the experiment running, or None."""
        with self.lock:
            return next((e.id for e in self.experiments.values() if e.state == "running"), None)

    def start(self, controllers: list[str], trials: int, seed: int) -> Experiment:
        """Start one; refused (409) while another runs.  The check and the registration are under
        one lock: checked apart, two requests at once both saw none running and both started."""
        params = {"controllers": controllers, "trials": trials, "seed": seed}
        with self._starting:
            running = self.running()
            if running is not None:
                raise ServiceError(
                    Reason.CONFLICT,
                    f"experiments: experiment {running} is already running (one at a time); wait for it to finish",
                )
            run_id = self.storage.create_run("experiment", params, ["none"])
            exp = Experiment(run_id, controllers, trials, seed)
            with self.lock:
                self.experiments[run_id] = exp
        queue = self._ctx.Queue()
        proc = self._ctx.Process(
            target=_worker,
            args=(str(self.config_path), controllers, trials, seed, queue),
            name=f"arcsync-experiment-{run_id}",
            daemon=True,
        )
        try:
            proc.start()
        except Exception as exc:  # else it would count as running for ever and refuse every other
            with self.lock:
                exp.state, exp.message, exp.ended_at = "failed", f"the worker did not start: {exc}", time.time()
            self.storage.finish_run(run_id, "failed", None, exp.message)
            raise
        threading.Thread(target=self._follow, args=(exp, proc, queue), daemon=True).start()
        return exp

    def _follow(self, exp: Experiment, proc: Any, queue: Any) -> None:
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
                    exp.progress = float(value)
                    continue
                exp.ended_at = time.time()
                if kind == "done":
                    exp.state, exp.progress, exp.results = "done", 1.0, value
                else:
                    exp.state, exp.message = "failed", str(value)
            self.storage.finish_run(
                exp.id,
                "done" if kind == "done" else "failed",
                exp.public().get("comparison") and {"results": exp.results},
                exp.message,
            )
            proc.join(5.0)
            return

    def get(self, exp_id: int) -> Experiment | None:
        with self.lock:
            exp = self.experiments.get(exp_id)
        if exp is not None:
            return exp
        with contextlib.suppress(Exception):
            run = self.storage.get_run(exp_id)
            if run["kind"] == "experiment":
                p = run["params"]
                done = Experiment(
                    exp_id,
                    p["controllers"],
                    p["trials"],
                    p["seed"],
                    state="interrupted" if run["state"] == "interrupted" else run["state"],
                    progress=1.0 if run["state"] == "done" else 0.0,
                    results=(run["metrics"] or {}).get("results"),
                    message=run["message"],
                )
                return done
        return None
