"""``arcsync serve`` probes the host's bare loop as it starts, and warns when the host is too noisy.

The warning's threshold and the probe's length are forced through the server's two test hooks
(environment variables of :mod:`server.bench.latency`): a threshold of 0 % of the period, which
any probe exceeds, and a probe far longer than the server takes to start.  No time is asserted:
what is checked is what the log says, and that the server answers while its probe still runs.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.bench.latency import SERVE_PROBE_ENV, WARN_SHARE_ENV, is_probe_process
from server.bench.service_load import child_pids
from tests.service_harness import Server, write_config

LONG_PROBE_S = 30.0
"""A start-up probe that outlasts the server's start-up many times over [s]."""


@pytest.fixture
def config(tmp_path: Path) -> Path:
    return write_config(tmp_path, server={"console": {"enabled": False}})


@pytest.fixture
def forced_warning(monkeypatch: pytest.MonkeyPatch, config: Path) -> Iterator[Server]:
    monkeypatch.setenv(WARN_SHARE_ENV, "0")
    server = Server(config, wait_probe=False)
    try:
        yield server
    finally:
        server.stop()


def test_serve_logs_the_probe_and_warns_above_the_bound(forced_warning: Server) -> None:
    from server.bench.launcher import wait_start_probe

    assert wait_start_probe(forced_warning.server) is not None  # what the harness waits for
    server = forced_warning
    server.wait_for(lambda: "arcsync.latency WARNING" in server.read_log(), timeout_s=30.0, what="the warning")
    log = server.read_log()
    info = next(line for line in log.splitlines() if "arcsync.latency INFO" in line)
    assert "latency probe: 1 s at 1000 µs: p99 |period - T|" in info and "SCHED_FIFO" in info
    warning = next(line for line in log.splitlines() if "arcsync.latency WARNING" in line)
    for part in ("p99 |period - T|", "at a period T of 1000 µs", "above the bound of 0 % of the period"):
        assert part in warning
    assert "The loop's timing figures (jitter, late periods) will be this host's" in warning
    assert server.get("/api/state").status_code == 200


def test_the_probe_does_not_delay_the_server_answering(monkeypatch: pytest.MonkeyPatch, config: Path) -> None:
    monkeypatch.setenv(SERVE_PROBE_ENV, str(LONG_PROBE_S))
    server = Server(config, wait_probe=False)  # returns once /healthz answers ok
    try:
        # Answering, and the probe has not reported: the server did not wait for it.
        assert server.get("/api/state").status_code == 200
        assert "latency probe" not in server.read_log()
        children = child_pids(server.proc.pid)
        probes = [pid for pid in children if is_probe_process(pid)]
        assert len(probes) == 1, "the probe runs in a process of its own"
    finally:
        server.stop()
    # Stopped by its SIGTERM (uvicorn's graceful shutdown ends by re-raising it), not killed after
    # the stop timeout: the probe did not hold the exit up, and it did not outlive the server.
    assert server.proc.returncode == -signal.SIGTERM, server.read_log()
    assert "Application shutdown complete" in server.read_log()
    server.wait_for(lambda: not _alive(probes[0]), timeout_s=10.0, what="the probe to end with its server")


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped by init, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"
