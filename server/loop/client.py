"""The API process's handle on the loop process: start it, send it commands, read its status, stop it.

A command crosses the pipe as a :class:`~server.machine.commands.Request` and comes back as an
:class:`~server.machine.commands.Answer`; :meth:`LoopClient.call` returns the result or raises the
machine's refusal as :class:`CommandRefused` (its reason and message), and :class:`LoopError`
when there is no answer.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from server.loop.launch import LoopBlocks, adopt, launch, start_early
from server.loop.messages import Ready, StartRefused
from server.loop.shared import LoopError
from server.machine.commands import Answer, Command, Refusal, Request, Result
from server.machine.refusal import CommandRefused

__all__ = ["LoopBlocks", "LoopClient", "LoopError", "start_early"]


class LoopClient:
    """The API process's handle on the loop process: start, call, events, telemetry, stop."""

    def __init__(self, config_path: Path, ring_seconds: float = 10.0, sample_period_s: float = 1e-3) -> None:
        self.config_path = config_path
        started = adopt(config_path, ring_seconds, sample_period_s) or launch(
            config_path, ring_seconds, sample_period_s
        )
        self.ring = started.ring
        self.status = started.status
        self.snapshot = started.snapshot
        self.estop = started.estop
        self._cached: tuple[int, dict[str, Any]] = (-1, {})
        self._commands = started.commands
        self._events = started.events
        self.process = started.process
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
            self.status.commands_sent += 1  # after the send: the loop that sees it finds the message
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
            self.status.commands_sent += 1
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(2.0)
        self.ring.close()
        self.status.close()
        self.snapshot.close()
        self.estop.close()
