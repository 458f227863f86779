"""The API process's handle on the state server (:mod:`server.api.state_server`): start it, adopt
it, stop it.

``serve`` starts the state server early, beside the loop process (:func:`start_early`, right after
:func:`server.loop.launch.start_early`, before the web stack is imported): it needs only the loop's
shared-memory names and a few config values, and so it answers ``GET /api/state`` as soon as the
loop has written its first row, while the API process is still importing FastAPI.  The app's
lifespan then adopts it (:func:`adopt_or_start`), or starts one if there is no early one for the
same spec (another caller of ``create_app``).

The state server is a plain ``python -m server.api.state_server`` child, not a multiprocessing
spawn: a spawned child first re-imports the parent's main module (``server.cli``, with the
numerical core and numba behind it), most of a second of imports it does not need.  Its spec
goes on its command line as JSON; it says ``ok`` (or why not) on a pipe of its own.

Standard library only: ``serve`` imports this before anything heavy.
"""

from __future__ import annotations

import atexit
import json
import os
import select
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from arcsync_core.errors import ArcsyncError

if TYPE_CHECKING:
    from server.config import ArcsyncConfig
    from server.loop.launch import LoopBlocks

START_TIMEOUT_S = 30.0
"""How long the state server may take to bind its port and say so [s]."""
BACKEND_KEEP_ALIVE_MARGIN_S = 10.0
"""Behind the state server uvicorn keeps an idle connection this much longer than the state
server ever reuses one (``keep_alive_timeout_s``) [s]: a request passed on the moment uvicorn
closes for idleness would get no answer (``serve`` sets uvicorn's ``timeout_keep_alive``)."""


class StateServerError(ArcsyncError):
    """The state server could not start (its port taken, say)."""


@dataclass(frozen=True)
class PublicAddress:
    """Where the state server listens (the API's public address) and where the API listens behind it."""

    host: str
    port: int
    backend_path: str


@dataclass(frozen=True)
class StateServerSpec:
    """Everything the state server needs, as plain values (JSON on its command line): where it
    listens, the loop's blocks, and the config values it applies (it reads no config)."""

    host: str
    port: int
    backend_path: str
    """The API's Unix socket."""
    data_dir: str
    ring_name: str
    status_name: str
    snapshot_name: str
    loop_pid: int
    parent_pid: int
    sample_period_s: float
    hal_kind: str
    stall_timeout_s: float
    retention_days: float
    max_trace_mb: float
    min_free_disk_mb: float
    max_header_bytes: int
    max_header_count: int
    max_body_bytes: int
    header_timeout_s: float
    keep_alive_s: float
    max_connections: int

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> StateServerSpec:
        return cls(**json.loads(text))


def state_server_spec(
    address: PublicAddress, cfg: ArcsyncConfig, data_dir: Path, loop: LoopBlocks, parent_pid: int
) -> StateServerSpec:
    """The spec of the state server for ``cfg``'s service at ``address``, reading ``loop``'s
    blocks, with the database folder ``data_dir``, for the API process ``parent_pid``."""
    limits = cfg.server.limits
    st = cfg.storage
    return StateServerSpec(
        address.host,
        address.port,
        address.backend_path,
        str(Path(data_dir).resolve()),
        loop.ring_name,
        loop.status_name,
        loop.snapshot_name,
        loop.pid,
        parent_pid,
        cfg.sample_period_s,
        cfg.hal.kind,
        cfg.loop.stall_timeout_s,
        st.retention_days,
        st.max_trace_mb,
        st.min_free_disk_mb,
        limits.max_header_bytes,
        limits.max_header_count,
        limits.max_body_bytes,
        limits.header_timeout_s,
        float(limits.keep_alive_timeout_s),
        limits.max_connections,
    )


class StateServerProcess:
    """A started state server: :meth:`wait_ready` until it listens, :meth:`stop` last."""

    def __init__(self, spec: StateServerSpec) -> None:
        self.spec = spec
        ours, theirs = os.pipe()
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "server.api.state_server", spec.to_json(), str(theirs)],
                cwd=Path(__file__).resolve().parents[2],
                pass_fds=(theirs,),
                stdin=subprocess.DEVNULL,
            )
        except BaseException:
            os.close(ours)
            raise
        finally:
            os.close(theirs)
        self._ready_fd: int | None = ours
        self._answer: str | None = None

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Wait until the state server listens; :class:`StateServerError` (and stopped) if it cannot."""
        if self._answer is None:
            self._answer = self._read_answer(timeout_s)
        if self._answer != "ok":
            self.stop()
            spec = self.spec
            raise StateServerError(f"state server: cannot serve {spec.host}:{spec.port}: {self._answer}")

    def _read_answer(self, timeout_s: float) -> str:
        fd = self._ready_fd
        assert fd is not None
        deadline = time.monotonic() + timeout_s
        data = b""
        try:
            while b"\n" not in data:
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([fd], [], [], left)[0]:
                    return f"no answer within {timeout_s:g} s"
                chunk = os.read(fd, 4096)
                if not chunk:
                    return f"exited with {self.process.poll()} before it listened"
                data += chunk
        finally:
            os.close(fd)
            self._ready_fd = None
        return data.split(b"\n", 1)[0].decode("utf-8", "replace")

    def stop(self) -> None:
        if self._ready_fd is not None:
            os.close(self._ready_fd)
            self._ready_fd = None
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(2.0)


_early: StateServerProcess | None = None


def start_early(spec: StateServerSpec) -> None:
    """Start the state server now, without waiting for it, for the app that will adopt it
    (:func:`adopt_or_start` with the same spec).  Stopped at exit if nobody adopts it."""
    global _early
    if _early is not None:
        _early.stop()
    _early = StateServerProcess(spec)
    atexit.register(_stop_early)


def _stop_early() -> None:
    global _early
    if _early is not None:
        _early.stop()
        _early = None


def adopt_or_start(spec: StateServerSpec) -> StateServerProcess:
    """The early state server if it was started with ``spec`` (another one is stopped), else a new
    one; returned once it listens (:class:`StateServerError` if it cannot)."""
    global _early
    server, _early = _early, None
    if server is not None and server.spec != spec:
        server.stop()
        server = None
    if server is None:
        server = StateServerProcess(spec)
    server.wait_ready()
    return server
