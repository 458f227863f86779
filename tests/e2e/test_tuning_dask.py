"""``arcsync tune --scheduler`` against a real Dask scheduler and two ``dask worker`` processes on
127.0.0.1, started here: a small campaign through them, and one where a worker is killed
mid-campaign and every evaluation is still recorded exactly once.

The scheduler and the workers stop by themselves even if this process dies: the scheduler after
``--idle-timeout`` without clients, each worker ``--death-timeout`` after losing the scheduler.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.paths import ROOT
from tests.tuning_helpers import SMALL_SPACE, campaign_files

START_TIMEOUT_S = 60.0
RUN_TIMEOUT_S = 240.0


@dataclass
class DaskCluster:
    address: str
    scheduler: subprocess.Popen[bytes]
    workers: list[subprocess.Popen[bytes]]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _module(name: str, *args: str, log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:
        return subprocess.Popen(
            [sys.executable, "-m", f"distributed.cli.{name}", *args],
            cwd=ROOT,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


def _workers_connected(address: str) -> int:
    from distributed import Client

    with Client(address, timeout=10) as client:
        return len(client.scheduler_info()["workers"])


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[DaskCluster]:
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    # Every listener on loopback: the scheduler's HTTP server too (its default is :8787 on all interfaces).
    scheduler = _module(
        "dask_scheduler",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--no-dashboard",
        "--dashboard-address",
        "127.0.0.1:0",
        "--idle-timeout",
        "120s",
        log=tmp_path / "scheduler.log",
    )
    procs = [scheduler]
    try:
        workers = [
            _module(
                "dask_worker",
                address,
                "--host",
                "127.0.0.1",
                "--nthreads",
                "1",
                "--nworkers",
                "1",
                "--no-nanny",
                "--no-dashboard",
                "--dashboard-address",
                "127.0.0.1:0",
                "--death-timeout",
                "20s",
                "--name",
                f"w{i}",
                log=tmp_path / f"worker{i}.log",
            )
            for i in range(2)
        ]
        procs += workers
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            try:
                if _workers_connected(address) == 2:
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline, (tmp_path / "scheduler.log").read_text()
            time.sleep(0.5)
        yield DaskCluster(address, scheduler, workers)
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                # A dask process asked to stop can take 20 s to close its comms; nothing of theirs
                # needs a clean exit here (the campaign's results are in SQLite already).
                p.wait(timeout=3)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)


def tune(config: Path, space: Path, address: str, budget: int, trials: int) -> subprocess.Popen[str]:
    args = ["--config", str(config), "--space", str(space), "--budget", str(budget), "--trials", str(trials)]
    return subprocess.Popen(
        [sys.executable, "-m", "server.cli", "tune", *args, "--seed", "3", "--scheduler", address, "--json"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ},
    )


def recorded(db: Path, campaign: int | None = None) -> list[tuple[int, int, str]]:
    if not db.exists():
        return []
    with sqlite3.connect(db, timeout=10) as conn:
        try:
            rows = conn.execute("SELECT campaign_id, idx, worker FROM evaluations ORDER BY campaign_id, idx").fetchall()
        except sqlite3.OperationalError:  # the client has not made the table yet
            return []
    return [r for r in rows if campaign is None or r[0] == campaign]


def processing_on(address: str, name: str) -> list[str]:
    """The task keys the scheduler has on the worker named ``name``."""
    from distributed import Client

    with Client(address, timeout=10) as client:
        info = client.scheduler_info()["workers"]
        worker = next(addr for addr, w in info.items() if w["name"] == name)
        return [str(k) for k in client.processing()[worker]]


def test_a_small_campaign_through_the_scheduler(tmp_path: Path, dask_cluster: DaskCluster) -> None:
    config, space = campaign_files(tmp_path)
    proc = tune(config, space, dask_cluster.address, 8, 3)
    out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["cluster"] == dask_cluster.address and summary["evaluated"] == 8
    rows = recorded(tmp_path / "data" / "tuning.sqlite3", summary["campaign_id"])
    assert [r[1] for r in rows] == list(range(8))
    assert len({r[2] for r in rows}) == 2  # both external workers evaluated
    assert Path(summary["figure"]).read_bytes().startswith(b"\x89PNG")
    assert {row["family"] for row in summary["holdout"]["families"]} == {"reference", "heavy"}


def test_a_worker_killed_mid_campaign_loses_no_evaluation(tmp_path: Path, dask_cluster: DaskCluster) -> None:
    space_data = {**SMALL_SPACE, "generation": 8}
    space_data["families"] = [
        *SMALL_SPACE["families"],
        {
            "name": "light",
            "overrides": {  # type: ignore[misc]
                "plant.theta_draw_range": [0.4, 0.6],
                "plant.coulomb_range_v": [0.02, 0.1],
            },
        },
    ]
    config, space = campaign_files(tmp_path, space_data)
    db = tmp_path / "data" / "tuning.sqlite3"
    budget = 32
    proc = tune(config, space, dask_cluster.address, budget, 60)
    try:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        held: list[str] = []
        while not (recorded(db) and held):  # mid-campaign, and the victim holds work
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline
            held = [k for k in processing_on(dask_cluster.address, "w0") if k.startswith("arcsync-tune-")]
            time.sleep(0.01)
        victim = dask_cluster.workers[0]
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=10)
        at_kill = len(recorded(db))
        out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert at_kill < budget  # the kill came mid-campaign
    assert proc.returncode == 0, err
    summary = json.loads(out)
    rows = recorded(db, summary["campaign_id"])
    assert [r[1] for r in rows] == list(range(budget))  # every candidate, each exactly once
    assert summary["evaluated"] == budget
    assert _workers_connected(dask_cluster.address) == 1
    # What the dead worker held was run again by the survivor (and, like everything, recorded once).
    lost = {int(k.rsplit("-", 1)[1]) for k in held}
    assert any(r[2].endswith(f":{dask_cluster.workers[1].pid}") for r in rows if r[1] in lost)
