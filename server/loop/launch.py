"""Starting the loop process: spawned first, then given its shared memory.

The loop process's own start (the interpreter, numpy and numba, the compiled kernel's cache) is
the longest item before ``serve``'s first answer, so ``serve`` spawns it first (:func:`spawn`),
before it loads the config, and starts it once the config is valid (:func:`start_early`: the
shared memory, numpy's, made then, and the loop's :class:`~server.loop.messages.LoopSpec` sent):
the two processes' starts run side by side on the host's two cores.  The
:class:`~server.loop.client.LoopClient` made later for the same config adopts that process
(:func:`adopt`) instead of starting one.

Standard library only at import: ``serve`` imports this before anything heavy, and a spawned
child imports nothing of it but :mod:`server.loop.entry`.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
from dataclasses import dataclass
from multiprocessing import resource_tracker
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import TYPE_CHECKING

from server.loop.entry import run_loop
from server.loop.messages import LoopSpec

if TYPE_CHECKING:
    from server.estop.channel import EstopChannel
    from server.loop.shared import SharedSnapshot, StatusBlock, TelemetryRing

__all__ = ["Launch", "LoopBlocks", "Spawned", "adopt", "launch", "spawn", "start_early"]


@dataclass(frozen=True)
class LoopBlocks:
    """A loop process's shared memory by name, and its pid: what another process needs to read it
    (the state server, :mod:`server.api.state_server`)."""

    ring_name: str
    status_name: str
    snapshot_name: str
    pid: int


@dataclass
class Spawned:
    """A loop process spawned and not yet told what to run: it imports, loads the compiled kernel,
    then waits for its :class:`~server.loop.messages.LoopSpec` (it touches no HAL before)."""

    commands: Connection
    events: Connection
    process: BaseProcess

    def abandon(self) -> None:
        """End the process now (a refused config, say).  Killed, not asked: it has no HAL and no
        machine yet, and asked it would only answer once it had loaded the kernel (tens of
        seconds when it compiles), which the refusal would wait for."""
        self.process.kill()
        self.process.join(2.0)
        self.commands.close()
        self.events.close()


@dataclass
class Launch:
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
        # Asked first: it may have its HAL up, which it disables on its way out.
        with contextlib.suppress(BrokenPipeError, OSError):
            self.commands.send(None)
            self.status.commands_sent += 1  # counted, as LoopClient counts its messages
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(2.0)
        for block in (self.ring, self.status, self.snapshot, self.estop):
            block.close()


def _key(config_path: Path | str, ring_seconds: float, sample_period_s: float) -> tuple[str, float, float]:
    return (str(Path(config_path).resolve()), float(ring_seconds), float(sample_period_s))


def spawn() -> Spawned:
    """Spawn a loop process, to be given its spec by :func:`launch`."""
    # The shared memory is made after the spawn, and the child attaches it by name: it must report
    # it to this process's resource tracker (started now, so that the spawn hands it to the
    # child), not start one of its own that would unlink the blocks when the child exits.
    resource_tracker.ensure_running()
    ctx = mp.get_context("spawn")
    commands, child_commands = ctx.Pipe(duplex=True)
    events, child_events = ctx.Pipe(duplex=False)
    process = ctx.Process(target=run_loop, args=(child_commands, child_events), name="arcsync-loop", daemon=True)
    process.start()
    child_commands.close()
    child_events.close()
    return Spawned(commands, events, process)


def launch(
    config_path: Path | str, ring_seconds: float, sample_period_s: float, spawned: Spawned | None = None
) -> Launch:
    """A loop process for ``config_path`` (``spawned``, or one spawned now) given its shared
    memory (a ring of ``ring_seconds`` / ``sample_period_s`` rows) and its spec."""
    if spawned is None:
        spawned = spawn()
    try:
        # Imported here, after the spawn: numpy is a few hundred ms of this process's start.
        from server.estop.channel import EstopChannel
        from server.loop.shared import SharedSnapshot, StatusBlock, TelemetryRing

        ring = TelemetryRing(int(ring_seconds / sample_period_s))
        status = StatusBlock()
        snapshot = SharedSnapshot()
        estop = EstopChannel()
        spec = LoopSpec(str(config_path), ring.name, status.name, snapshot.name, os.getpid(), estop.name)
        spawned.commands.send(spec)
    except BaseException:
        spawned.abandon()  # told nothing, it has nothing to stop
        raise
    key = _key(config_path, ring_seconds, sample_period_s)
    return Launch(key, ring, status, snapshot, estop, spawned.commands, spawned.events, spawned.process)


_early: Launch | None = None


def start_early(
    config_path: Path | str, sample_period_s: float, ring_seconds: float = 10.0, spawned: Spawned | None = None
) -> LoopBlocks:
    """Start the loop process now, for the :class:`~server.loop.client.LoopClient` that will be
    made later for the same config, period and ring (it adopts this process instead of starting
    one); its blocks.

    ``serve`` calls this before importing the web stack: the loop process's own start (its
    imports, loading the compiled kernel, building the machine) then runs beside the API
    process's instead of after it.  ``spawned``: the process, if it was spawned before the config
    was loaded (``serve`` does, so that its imports run beside the config's validation).  Nothing
    moves: the loop starts disabled either way.
    """
    global _early
    if _early is not None:
        _early.abandon()
    _early = launch(config_path, ring_seconds, sample_period_s, spawned)
    return _early.blocks


def adopt(config_path: Path | str, ring_seconds: float, sample_period_s: float) -> Launch | None:
    """The early start for this config, ring and period, if there is one (an early start for
    another is stopped)."""
    global _early
    started, _early = _early, None
    if started is not None and started.key != _key(config_path, ring_seconds, sample_period_s):
        started.abandon()
        return None
    return started
