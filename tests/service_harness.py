"""Start the real service (uvicorn on 127.0.0.1, its loop process, SQLite) for a test.

Each server gets its own copy of a config in a temporary folder, so its database and token
live there; it is terminated (then killed) when the test is done, whatever happened.  The
process is started and stopped by :mod:`server.bench.launcher`, the one launcher the benchmarks
use too.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import yaml

from server.bench.launcher import ServiceBenchError, start_server, stop_server, wait_healthy, wait_start_probe
from server.client import ArcsyncClient
from tests.paths import REFERENCE

TOKEN = "test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def write_config(folder: Path, **overrides: Any) -> Path:
    """A copy of the reference config in ``folder`` with top-level sections updated."""
    data = yaml.safe_load(REFERENCE.read_text())
    for section, values in overrides.items():
        data.setdefault(section, {}).update(values)
    path = folder / "config.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


FINISHED_MOVE_STATES = ("done", "aborted", "failed")
"""States a move does not leave."""


class Server:
    """A running ``arcsync serve`` process and an HTTP client for it."""

    def __init__(self, config: Path, *, wait_probe: bool = True, extra_args: tuple[str, ...] = ()) -> None:
        self.config = config
        # The server's output goes to ``server-<port>.log`` beside the config (read_log reads it).
        self.server = start_server(config, TOKEN, extra_args=extra_args)
        self.proc = self.server.proc
        self.port = self.server.port
        self.url = self.server.url
        self.http = httpx.Client(base_url=self.url, timeout=10.0)
        self.estop_port: int | None = None
        """The e-stop listener's port (None: ``server.estop.enabled`` is false)."""
        try:
            wait_healthy(self.server)
            if wait_probe:
                # The server's 1 s start-up probe of the host spins at the loop's priority: a test
                # acts after it, on a machine as quiet as it was before serve probed at all.
                wait_start_probe(self.server)
        except ServiceBenchError as exc:
            self.stop()
            first_line = str(exc).splitlines()[0]
            raise RuntimeError(f"server did not start ({first_line}): {self.read_log()}") from exc
        # Asked through this client, which then holds its keep-alive connection from the start
        # (tests of the connection limit count it).
        self.estop_port = self.http.get("/healthz").json().get("estop_port")

    def read_log(self) -> str:
        return self.server.log_path.read_text()

    def get(self, path: str, **kw: Any) -> httpx.Response:
        return self.http.get(path, **kw)

    def post(self, path: str, body: Any = None, auth: bool = True, **kw: Any) -> httpx.Response:
        headers = AUTH if auth else {}
        return self.http.post(path, json=body, headers=headers, **kw)

    def state(self) -> dict[str, Any]:
        data: dict[str, Any] = self.get("/api/state").json()
        return data

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float = 10.0, what: str = "condition") -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}")
            time.sleep(0.02)

    def wait_move(
        self, move_id: int, states: tuple[str, ...] = FINISHED_MOVE_STATES, timeout_s: float = 15.0
    ) -> dict[str, Any]:
        """Wait until move ``move_id`` is in one of ``states``; the move as REST gives it."""
        self.wait_for(lambda: self.get(f"/api/moves/{move_id}").json()["state"] in states, timeout_s, f"move {move_id}")
        move: dict[str, Any] = self.get(f"/api/moves/{move_id}").json()
        return move

    def enable(self) -> None:
        """Enabled and at rest, whatever the state: reset a latch, stop a move, enable."""
        state = self.state()["state"]
        if state in ("fault", "estop"):
            assert self.post("/api/reset").status_code == 200
        elif state == "moving":
            self.post("/api/stop")
            self.wait_for(lambda: self.state()["state"] == "enabled", what="enabled")
        if self.state()["state"] == "disabled":
            r = self.post("/api/enable")
            assert r.status_code == 200, r.text
        self.wait_for(lambda: self.state()["state"] == "enabled" and not self.state()["braking"], what="enabled")

    def kill9(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        self.http.close()
        stop_server(self.server)


@contextlib.contextmanager
def rest_server(folder: Path, **overrides: Any) -> Iterator[Server]:
    """A :class:`Server` on a copy of the reference config in ``folder`` for a module of REST
    tests: its database in ``folder/data``, the console off, top-level sections updated by
    ``overrides`` (as :func:`write_config`); stopped at the end, whatever happened."""
    server_section = {"data_dir": "data", "console": {"enabled": False}, **overrides.pop("server", {})}
    srv = Server(write_config(folder, server=server_section, **overrides))
    try:
        yield srv
    finally:
        srv.stop()


@contextlib.contextmanager
def operator(server: Server, *, enable: bool = True, home_duration_s: float | None = None) -> Iterator[ArcsyncClient]:
    """A client of ``server`` holding the token, for one test: the machine enabled first
    (``enable``), and moved back to 0 mm over ``home_duration_s`` [s] when an earlier test left
    the axes elsewhere (None: left where they are); closed at the end."""
    with ArcsyncClient(server.url, TOKEN) as client:
        if enable:
            server.enable()
        if home_duration_s is not None and any(abs(p) > 1e-3 for p in client.state()["desired_mm"]):
            client.move([0.0, 0.0, 0.0], duration_s=home_duration_s)
        yield client
