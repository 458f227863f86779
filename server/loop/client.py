"""The API process's handle on the loop process: start it, send it commands, read its status, stop it.

A command crosses the pipe as a :class:`~server.machine.commands.Request` and comes back as an
:class:`~server.machine.commands.Answer`; :meth:`LoopClient.call` returns the result or raises the
machine's refusal as :class:`CommandRefused` (its reason and message), and :class:`LoopError`
when there is no answer.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

from server.estop.channel import EstopChannel
from server.loop.process import LoopSpec, Ready, StartRefused, loop_main
from server.loop.shared import LoopError, SharedSnapshot, StatusBlock, TelemetryRing
from server.machine.commands import Answer, Command, Refusal, Request, Result
from server.machine.refusal import CommandRefused

__all__ = ["LoopBlocks", "LoopClient", "LoopError", "start_early"]


@dataclass(frozen=True)
class LoopBlocks:
    """A loop process's shared memory by name, and its pid: what another process needs to read it
    (the state server, :mod:`server.api.state_server`)."""

    ring_name: str
    status_name: str
    snapshot_name: str
    pid: int


@dataclass
class _Launch:
    """A loop process started, with its shared memory and pipes, not yet heard from."""

    key: tuple[str, float, float]
    ring: TelemetryRing
    status: StatusBlock
    snapshot: SharedSnapshot
    estop: EstopChannel
    commands: Connection
    events: Connection
    process: BaseProcess

    @property
    def blocks(self) -> LoopBlocks:
        return LoopBlocks(self.ring.name, self.status.name, self.snapshot.name, int(self.process.pid or 0))

    def abandon(self) -> None:
        """Stop the process and release the shared memory (an early start nobody adopted)."""
        with contextlib.suppress(BrokenPipeError, OSError):
            self.commands.send(None)
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(2.0)
        for block in (self.ring, self.status, self.snapshot, self.estop):
            block.close()


def _key(config_path: Path | str, ring_seconds: float, sample_period_s: float) -> tuple[str, float, float]:
    return (str(Path(config_path).resolve()), float(ring_seconds), float(sample_period_s))


def _launch(config_path: Path | str, ring_seconds: float, sample_period_s: float) -> _Launch:
    capacity = int(ring_seconds / sample_period_s)
    ring = TelemetryRing(capacity)
    status = StatusBlock()
    snapshot = SharedSnapshot()
    estop = EstopChannel()
    ctx = mp.get_context("spawn")
    commands, child_commands = ctx.Pipe(duplex=True)
    events, child_events = ctx.Pipe(duplex=False)
    spec = LoopSpec(str(config_path), ring.name, status.name, snapshot.name, os.getpid(), estop.name)
    process = ctx.Process(target=loop_main, args=(spec, child_commands, child_events), name="arcsync-loop", daemon=True)
    process.start()
    child_commands.close()
    child_events.close()
    return _Launch(
        _key(config_path, ring_seconds, sample_period_s), ring, status, snapshot, estop, commands, events, process
    )


_early: _Launch | None = None


def start_early(config_path: Path | str, sample_period_s: float, ring_seconds: float = 10.0) -> LoopBlocks:
    """Start the loop process now, for the :class:`LoopClient` that will be made later for the
    same config, period and ring (it adopts this process instead of starting one); its blocks.

    ``serve`` calls this before importing the web stack: the loop process's own start (its
    imports, loading the compiled kernel, building the machine) then runs beside the API
    process's instead of after it.  Nothing moves: the loop starts disabled either way.
    """
    global _early
    if _early is not None:
        _early.abandon()
    _early = _launch(config_path, ring_seconds, sample_period_s)
    return _early.blocks


def _adopt(key: tuple[str, float, float]) -> _Launch | None:
    """The early start for ``key``, if there is one (an early start for another key is stopped)."""
    global _early
    launch, _early = _early, None
    if launch is not None and launch.key != key:
        launch.abandon()
        return None
    return launch


class LoopClient:
    """The API process's handle on the loop process: start, call, events, telemetry, stop."""

    def __init__(self, config_path: Path, ring_seconds: float = 10.0, sample_period_s: float = 1e-3) -> None:
        self.config_path = config_path
        key = _key(config_path, ring_seconds, sample_period_s)
        launch = _adopt(key) or _launch(config_path, ring_seconds, sample_period_s)
        self.ring = launch.ring
        self.status = launch.status
        self.snapshot = launch.snapshot
        self.estop = launch.estop
        self._cached: tuple[int, dict[str, Any]] = (-1, {})
        self._commands = launch.commands
        self._events = launch.events
        self.process = launch.process
        self._lock = threading.Lock()
        self._next_id = 0
        self.realtime = False
        if not self._commands.poll(30.0):
            self.stop()
            raise LoopError("loop: the loop process did not start within 30 s")
        hello: Ready | StartRefused = self._commands.recv()
        if isinstance(hello, StartRefused):
            self.stop()
            raise LoopError(f"loop: start-up refused: {hello.error}")
        self.realtime = hello.realtime

    @property
    def blocks(self) -> LoopBlocks:
        """The loop's shared memory by name, and its pid."""
        return LoopBlocks(self.ring.name, self.status.name, self.snapshot.name, int(self.process.pid or 0))

    @property
    def events(self) -> Connection:
        return self._events

    def call(self, command: Command, timeout_s: float = 2.0) -> Result:
        """Send one command, applied at a cycle boundary; returns its result, or raises
        :class:`CommandRefused` (the machine's reason and message) or :class:`LoopError` (no answer)."""
        with self._lock:
            if not self.process.is_alive():
                raise LoopError("loop: the loop process is not running")
            self._next_id += 1
            req_id = self._next_id
            self._commands.send(Request(req_id, command))
            deadline = time.monotonic() + timeout_s
            while True:
                left = deadline - time.monotonic()
                if left <= 0 or not self._commands.poll(left):
                    raise LoopError(f"loop: no answer to {command.op} within {timeout_s} s")
                answer: Answer = self._commands.recv()
                if answer.id == req_id:
                    break
        if isinstance(answer.outcome, Refusal):
            raise CommandRefused(answer.outcome.message, answer.outcome.reason)
        return answer.outcome

    def machine_status(self) -> dict[str, Any]:
        """The machine's status (as the ``status`` command answers it) without a round trip: the
        loop's latest published snapshot plus the tick and peak following error of the status block."""
        got = self.snapshot.read()
        if got is None:
            raise LoopError("loop: no status published yet")
        seq, document = got
        if seq != self._cached[0]:
            self._cached = (seq, json.loads(document))
        status = dict(self._cached[1])
        status["tick"] = int(self.status.tick)
        status["peak_following_error_mm"] = [float(x) for x in self.status.peak_following_error_mm]
        return status

    def stop(self) -> None:
        with self._lock, contextlib.suppress(BrokenPipeError, OSError):
            self._commands.send(None)
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(2.0)
        self.ring.close()
        self.status.close()
        self.snapshot.close()
        self.estop.close()
