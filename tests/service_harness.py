"""Start the real service (uvicorn on 127.0.0.1, its loop process, SQLite) for a test.

Each server gets its own copy of a config in a temporary folder, so its database and token
live there; it is terminated (then killed) when the test is done, whatever happened.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import yaml

from tests.paths import ROOT

TOKEN = "test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def write_config(folder: Path, **overrides: Any) -> Path:
    """A copy of the reference config in ``folder`` with top-level sections updated."""
    data = yaml.safe_load((ROOT / "configs" / "reference.yaml").read_text())
    for section, values in overrides.items():
        data.setdefault(section, {}).update(values)
    path = folder / "config.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


FINISHED_MOVE_STATES = ("done", "aborted", "failed")
"""States a move does not leave."""


class Server:
    """A running ``arcsync serve`` process and an HTTP client for it."""

    def __init__(self, config: Path) -> None:
        self.config = config
        self.port = free_port()
        env = {**os.environ, "ARCSYNC_TOKEN": TOKEN}
        self.log = open(config.parent / f"server-{self.port}.log", "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            # The e-stop listener on any free port (the default, the API's port + 1, could be taken).
            [
                sys.executable,
                "-m",
                "server.cli",
                "serve",
                "--config",
                str(config),
                "--port",
                str(self.port),
                "--estop-port",
                "0",
            ],
            cwd=ROOT,
            env=env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )
        self.url = f"http://127.0.0.1:{self.port}"
        self.http = httpx.Client(base_url=self.url, timeout=10.0)
        deadline = time.monotonic() + 60
        self.estop_port: int | None = None
        """The e-stop listener's port (None: ``server.estop.enabled`` is false)."""
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited at start-up: {self.read_log()}")
            try:
                health = self.http.get("/healthz")
                if health.status_code == 200:
                    self.estop_port = health.json().get("estop_port")
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"server did not start: {self.read_log()}")
            time.sleep(0.2)

    def read_log(self) -> str:
        self.log.flush()
        return (self.config.parent / f"server-{self.port}.log").read_text()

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
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.log.close()
