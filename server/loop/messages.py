"""What the API process and the loop process first say to each other over the command pipe.

The API process sends a :class:`LoopSpec` (the config file and the shared memory's names) once the
loop process runs; the loop answers :class:`Ready` when its machine runs, or :class:`StartRefused`.
Standard library only: the API process imports this before it spawns the loop.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LoopSpec:
    """What the loop process needs to build its machine: the config file and the IPC names."""

    config_path: str
    ring_name: str
    status_name: str
    snapshot_name: str
    parent_pid: int
    estop_name: str


@dataclass(frozen=True)
class Ready:
    """The loop's first message once its machine runs: whether it got real-time priority, its pid."""

    realtime: bool
    pid: int


@dataclass(frozen=True)
class StartRefused:
    """The loop's only message when it cannot start (bad config, bus load, a drive that does not answer)."""

    error: str
