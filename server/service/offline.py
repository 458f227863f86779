"""Offline jobs started over REST (batch experiments, tuning campaigns), each in a worker process.

A worker is a process of its own (``spawn``, and it lowers its own priority), so that neither the
live loop (its own process) nor the API's event loop shares its CPU time on an equal footing.  It
reports ``("progress", fraction)`` and at the end ``("done", results)`` or ``("failed", message)``
on a queue; a thread of the service follows the queue and stores the end as the job's run, so
that a finished job survives a restart.  One job of a kind runs at a time: the check and the
registration are under one lock (checked apart, two requests at once both saw none running and
both started).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.storage import Storage

STOP_TIMEOUT_S = 10.0
"""How long closing the service waits for a worker to end after asking it to [s]."""

POLL_S = 1.0
"""How often the follower looks at a silent worker to see whether it died [s]."""


@dataclass
class OfflineJob:
    """One job as the API reports it; a subclass adds its parameters as fields
    (:meth:`params`)."""

    id: int
    state: str = "running"
    progress: float = 0.0
    created_at: float = field(default_factory=time.time)
    ended_at: float | None = None
    results: dict[str, Any] | None = None
    message: str | None = None

    def params(self) -> dict[str, Any]:
        """The parameters it was started with, as stored in its run (the subclass's fields)."""
        raise NotImplementedError

    def public(self) -> dict[str, Any]:
        """The JSON body of ``GET /api/<kind>/{id}``."""
        return {
            "id": self.id,
            "state": self.state,
            "progress": round(self.progress, 4),
            **self.params(),
            "created_at": self.created_at,
            "ended_at": self.ended_at,
            "message": self.message,
            "results": self.results,
        }


J = TypeVar("J", bound=OfflineJob)


class OfflineRunner(Generic[J]):
    """Starts jobs of one kind in worker processes, follows them, and finds finished ones in
    storage.  ``kind`` is the run kind and the REST path's noun (``experiment``, ``tuning``);
    ``restore`` rebuilds a job from a stored run's id and params."""

    def __init__(
        self,
        storage: Storage,
        kind: str,
        path: str,
        noun: str,
        restore: Callable[[int, dict[str, Any]], J],
    ) -> None:
        self.storage = storage
        self.kind = kind
        self._path = path
        self._noun = noun
        self._restore = restore
        self.lock = threading.Lock()
        self._starting = threading.Lock()
        self.jobs: dict[int, J] = {}
        self._procs: dict[int, Any] = {}
        self._ctx = mp.get_context("spawn")

    def running(self) -> int | None:
        """The id of the job running, or None."""
        with self.lock:
            return next((j.id for j in self.jobs.values() if j.state == "running"), None)

    def busy(self) -> bool:
        return self.running() is not None

    def start(
        self,
        params: dict[str, Any],
        make: Callable[[int], J],
        target: Callable[..., None],
        args: tuple[Any, ...],
        *,
        daemon: bool = True,
    ) -> J:
        """Register a job (a run of :attr:`kind` with ``params``; ``make`` builds it from the
        run's id) and start ``target(*args, queue)`` in a worker; refused (409) while another
        runs.  ``daemon`` False lets the worker start processes of its own (a Dask cluster);
        :meth:`close` ends it with the service either way."""
        with self._starting:
            running = self.running()
            if running is not None:
                raise ServiceError(
                    Reason.CONFLICT,
                    f"{self._path}: {self._noun} {running} is already running (one at a time); wait for it to finish",
                )
            run_id = self.storage.create_run(self.kind, params, ["none"])
            job = make(run_id)
            with self.lock:
                self.jobs[run_id] = job
        queue = self._ctx.Queue()
        proc = self._ctx.Process(
            target=target, args=(*args, queue), name=f"arcsync-{self.kind}-{run_id}", daemon=daemon
        )
        try:
            proc.start()
        except Exception as exc:  # else it would count as running for ever and refuse every other
            with self.lock:
                job.state, job.message, job.ended_at = "failed", f"the worker did not start: {exc}", time.time()
            self.storage.finish_run(run_id, "failed", None, job.message)
            raise
        with self.lock:
            self._procs[run_id] = proc
        threading.Thread(target=self._follow, args=(job, proc, queue), daemon=True).start()
        return job

    def _follow(self, job: J, proc: Any, queue: Any) -> None:
        while True:
            try:
                kind, value = queue.get(timeout=POLL_S)
            except Exception:
                if not proc.is_alive():
                    kind, value = "failed", f"the worker exited (code {proc.exitcode})"
                else:
                    continue
            with self.lock:
                if kind == "progress":
                    job.progress = float(value)
                    continue
                job.ended_at = time.time()
                if kind == "done":
                    job.state, job.progress, job.results = "done", 1.0, value
                else:
                    job.state, job.message = "failed", str(value)
            self.storage.finish_run(
                job.id,
                "done" if kind == "done" else "failed",
                {"results": job.results} if job.results else None,
                job.message,
            )
            proc.join(STOP_TIMEOUT_S)
            with self.lock:
                self._procs.pop(job.id, None)
            return

    def get(self, job_id: int) -> J | None:
        """The job, from this service's memory or (finished before a restart) from storage."""
        with self.lock:
            found = self.jobs.get(job_id)
        if found is not None:
            return found
        with contextlib.suppress(Exception):
            run = self.storage.get_run(job_id)
            if run["kind"] == self.kind:
                job = self._restore(job_id, run["params"])
                job.state = run["state"]
                job.progress = 1.0 if run["state"] == "done" else 0.0
                job.results = (run["metrics"] or {}).get("results")
                job.message = run["message"]
                return job
        return None

    def require(self, job_id: int) -> J:
        """:meth:`get`, refused (404) when there is no such job."""
        found = self.get(job_id)
        if found is None:
            raise ServiceError(Reason.NOT_FOUND, f"{self._path}/{job_id}: no such {self._noun}")
        return found

    def close(self) -> None:
        """End the running workers when the service stops (a tuning worker's cluster with it)."""
        with self.lock:
            procs = list(self._procs.values())
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
            proc.join(STOP_TIMEOUT_S)
            if proc.is_alive():
                proc.kill()
