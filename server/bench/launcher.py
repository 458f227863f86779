"""The one way the benchmarks and the tests start a real ``arcsync serve`` process, and stop it.

:func:`start_server` runs ``python -m server.cli serve`` on 127.0.0.1, on a free port and with the
e-stop listener on a free port too, writing the server's output to a log file (a file, not a pipe:
nobody reads the output while it runs, and a full pipe would block uvicorn's logging and so its
request handling).  :func:`wait_healthy` waits until ``/healthz`` says ok, :func:`wait_start_probe`
until the server's 1 s start-up probe of the host has reported; :func:`stop_server`
sends SIGTERM (uvicorn's lifespan then disables the machine and stops the loop) and kills the
server if it does not stop in time.  :func:`copy_config` makes the copy of a config a benchmark
runs on, with its database in the copy's own folder.

The loop process exits by itself when its API process is gone, so a killed server leaves no loop
spinning behind it.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import yaml

from arcsync_core.errors import ArcsyncError

ROOT = Path(__file__).resolve().parents[2]
"""The project root: the server is started from here, so ``python -m server.cli`` finds the package."""
HOST = "127.0.0.1"
"""The server binds loopback only."""
STARTUP_TIMEOUT_S = 60.0
"""How long the server may take to answer ``/healthz`` [s] (the loop process builds its machine first)."""
STOP_TIMEOUT_S = 15.0
"""How long the server may take to shut down after SIGTERM before it is killed [s]."""
KILL_WAIT_S = 5.0
"""How long to wait for the killed server to be reaped [s]."""
HEALTH_POLL_S = 0.2
"""``/healthz`` is asked this often while the server starts [s]."""
PROBE_WAIT_S = 15.0
"""How long to wait for the server's start-up probe to report [s] (it takes 1 s once the server listens)."""
PROBE_LOG_MARK = " arcsync.latency "
"""What the start-up probe's log lines carry (its logger's name, between the time and the level)."""


class ServiceBenchError(ArcsyncError):
    """The server under test did not start or did not answer as a benchmark needs."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago.

    Bound and released at once: another process could take it meanwhile, but that race is far
    less likely than a clash on a fixed port.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        port: int = s.getsockname()[1]
        return port


def copy_config(config: Path, workdir: Path) -> Path:
    """A copy of ``config`` in ``workdir`` whose database lives in ``workdir/data``.

    A relative data_dir (the reference's ``../data``) would otherwise land beside the temporary
    folder, shared by every run.
    """
    data: dict[str, Any] = yaml.safe_load(config.read_text(encoding="utf-8"))
    data.setdefault("server", {})["data_dir"] = "data"
    copy = workdir / config.name
    copy.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True), encoding="utf-8")
    return copy


def log_tail(path: Path, n_chars: int = 2000) -> str:
    """The last ``n_chars`` characters of a server log (``(no log)`` if it cannot be read)."""
    try:
        return path.read_text(encoding="utf-8", errors="replace")[-n_chars:]
    except OSError:
        return "(no log)"


@dataclass
class ServerProcess:
    """A started ``arcsync serve``: its process, where it listens and where its output goes."""

    proc: subprocess.Popen[bytes]
    port: int
    """The API's port on 127.0.0.1."""
    log_path: Path
    """The server's stdout and stderr, both."""

    @property
    def url(self) -> str:
        """The API's base URL, ``http://127.0.0.1:<port>``."""
        return f"http://{HOST}:{self.port}"


def start_server(
    config: Path, token: str, *, log_path: Path | None = None, extra_args: tuple[str, ...] = ()
) -> ServerProcess:
    """Start ``arcsync serve --config config`` with ``ARCSYNC_TOKEN=token`` (and ``extra_args``,
    ``--no-state-server`` say); do not wait for it.

    The API listens on a free port of 127.0.0.1 and the e-stop listener on any free port (the
    default, the API's port + 1, could be taken).  The output goes to ``log_path`` (default:
    ``server-<port>.log`` beside the config).  The config is used as it is: its database lands
    where its ``data_dir`` says (see :func:`copy_config`).
    """
    port = free_port()
    log_path = log_path if log_path is not None else config.parent / f"server-{port}.log"
    env = dict(os.environ, ARCSYNC_TOKEN=token)
    command = [sys.executable, "-m", "server.cli", "serve", "--config", str(config)]
    command += ["--host", HOST, "--port", str(port), "--estop-port", "0", *extra_args]
    with log_path.open("wb") as log:
        # The child has its own copy of the file descriptor: closing ours does not close its output.
        proc = subprocess.Popen(command, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    return ServerProcess(proc, port, log_path)


def wait_healthy(server: ServerProcess, timeout_s: float = STARTUP_TIMEOUT_S) -> dict[str, Any]:
    """Wait until ``/healthz`` answers 200 (``ok``); its body (``estop_port`` among it).

    Raises :class:`ServiceBenchError`, with the log's tail, if the server exits first or is not
    healthy within ``timeout_s`` [s].
    """
    deadline = time.monotonic() + timeout_s
    with httpx.Client(base_url=server.url, timeout=2.0) as client:
        while time.monotonic() < deadline:
            if server.proc.poll() is not None:
                raise ServiceBenchError(
                    f"server: exited with {server.proc.returncode} at start-up:\n{log_tail(server.log_path)}"
                )
            with contextlib.suppress(httpx.HTTPError, ValueError):
                health = client.get("/healthz")
                body: dict[str, Any] = health.json()
                if health.status_code == 200 and body.get("ok"):
                    return body
            time.sleep(HEALTH_POLL_S)
    raise ServiceBenchError(f"server: no healthy /healthz within {timeout_s:g} s:\n{log_tail(server.log_path)}")


def wait_start_probe(server: ServerProcess, timeout_s: float = PROBE_WAIT_S) -> str | None:
    """Wait until the server's start-up probe of the host (``serve`` runs one for 1 s once it
    listens, :mod:`server.bench.latency`) has logged its figures; that line, or None if it has not
    within ``timeout_s`` [s] (or the server exited).

    A benchmark measures, and a test acts, only after it: the probe spins at the loop's SCHED_FIFO
    priority and would otherwise share the first second of a run with it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and server.proc.poll() is None:
        for line in log_tail(server.log_path, 1_000_000).splitlines():
            if PROBE_LOG_MARK in line:
                return line
        time.sleep(HEALTH_POLL_S)
    return None


def stop_server(server: ServerProcess) -> None:
    """SIGTERM (a graceful shutdown: the lifespan disables the machine and stops the loop), then
    SIGKILL if the server has not exited within :data:`STOP_TIMEOUT_S`.  Nothing if it has exited."""
    proc = server.proc
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(KILL_WAIT_S)


@contextlib.contextmanager
def running_server(config: Path, token: str, *, log_path: Path | None = None) -> Iterator[ServerProcess]:
    """:func:`start_server`, :func:`wait_healthy` and :func:`wait_start_probe` on entry, :func:`stop_server` on
    exit, whatever happens."""
    server = start_server(config, token, log_path=log_path)
    try:
        wait_healthy(server)
        wait_start_probe(server)
        yield server
    finally:
        stop_server(server)
