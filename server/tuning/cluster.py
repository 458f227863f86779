"""Where a campaign's evaluations run: a ``distributed.LocalCluster`` of ``workers`` processes
on this machine, or the Dask scheduler at ``tcp://HOST:PORT`` and whatever workers it has.

Each local worker is one process with one thread: the evaluations are independent batches of
simulated trials, so processes scale them without sharing a GIL, and one thread per worker
leaves no nested parallelism (the simulation inside runs ``workers=1``).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from contextlib import contextmanager

from distributed import Client, LocalCluster

from arcsync_core.errors import ParameterError

SCHEDULER_ADDRESS = re.compile(r"^tcp://[A-Za-z0-9.\-\[\]:]+:\d{1,5}$")
CONNECT_TIMEOUT_S = 30.0


def check_scheduler(address: str) -> str:
    """``address`` if it reads ``tcp://HOST:PORT`` with a port in 1-65535, else ParameterError."""
    if not SCHEDULER_ADDRESS.match(address) or not 1 <= int(address.rsplit(":", 1)[1]) <= 65535:
        raise ParameterError(f"--scheduler: {address!r} must be tcp://HOST:PORT with a port in [1, 65535]")
    return address


@contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[Client]:
    """A client on ``scheduler`` or on a local cluster of ``workers`` single-thread processes;
    closed (and the local cluster shut down) on exit."""
    if scheduler is not None:
        try:
            client = Client(check_scheduler(scheduler), timeout=CONNECT_TIMEOUT_S)
        except OSError as exc:
            raise ParameterError(f"--scheduler: cannot reach {scheduler}: {exc}") from None
        try:
            yield client
        finally:
            client.close()
        return
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        # The scheduler's HTTP server (health, metrics) still starts: on a free loopback port,
        # not on 8787 of every interface.
        scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
        silence_logs=logging.ERROR,
        # numba would start a thread per core in each worker that the worker never uses.
        env={"NUMBA_NUM_THREADS": "1"},
    )
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def describe(workers: int, scheduler: str | None) -> str:
    return scheduler if scheduler is not None else f"local:{workers}"
