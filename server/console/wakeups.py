"""viser's message buffers woken only on their own event loop's thread.

viser 1.1.1 (pinned) pushes each message into an ``AsyncMessageBuffer`` and then calls
``message_event.set()`` on the buffer's ``asyncio.Event`` directly, from whatever thread pushed
it, before it also schedules the same call with ``call_soon_threadsafe``.  An ``asyncio.Event``
belongs to one loop: ``set`` walks its waiters' deque and resolves their futures.  From the
console's publisher thread (and viser's own callback pool) that walk races viser's event loop
adding and removing waiters; once it raised ``RuntimeError: deque mutated during iteration``
in the middle of a frame ("console: publishing a frame failed"), and a future resolved off its
loop wakes nobody until the loop next runs by itself.

So every buffer viser makes gets a :class:`LoopEvent` for ``message_event``: ``set`` from the
loop's own thread is the plain one, ``set`` from any other thread is handed to the loop with
``call_soon_threadsafe``, which is what viser's next line does anyway.  The wake-up then always
happens on the loop, and the push itself stays under viser's own ``buffer_lock``.

How: viser builds its buffers through the name ``AsyncMessageBuffer`` in
``viser.infra._infra`` at call time (the broadcast buffer when its server thread starts, one
per client at each connection), so :func:`install` puts a subclass there, once per process,
before the first :class:`viser.ViserServer` is made.  :func:`installed_on` lets the start-up
check a running server, so a viser whose internals moved fails loudly rather than racing.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import threading
from typing import Any

from viser.infra import _async_message_buffer, _infra

_lock = threading.Lock()


class LoopEvent(asyncio.Event):
    """An :class:`asyncio.Event` of ``loop`` whose :meth:`set` may be called from any thread."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self.owner_loop = loop

    def set(self) -> None:
        try:
            running: asyncio.AbstractEventLoop | None = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self.owner_loop:
            super().set()
            return
        # A closed loop (the server stopped) has nobody left to wake.
        with contextlib.suppress(RuntimeError):
            self.owner_loop.call_soon_threadsafe(super().set)


@dataclasses.dataclass
class LoopBoundBuffer(_async_message_buffer.AsyncMessageBuffer):
    """viser's buffer with a :class:`LoopEvent` for ``message_event`` (its only cross-thread ``set``)."""

    def __post_init__(self) -> None:
        self.message_event = LoopEvent(self.event_loop)


def install() -> None:
    """Make viser build :class:`LoopBoundBuffer` from now on (idempotent)."""
    with _lock:
        setattr(_infra, "AsyncMessageBuffer", LoopBoundBuffer)  # noqa: B010 (not an export of viser's)


def installed_on(server: Any) -> bool:
    """Whether a running :class:`viser.ViserServer`'s broadcast buffer is a :class:`LoopBoundBuffer`."""
    websock = getattr(server, "_websock_server", None)
    buffer = getattr(websock, "_broadcast_buffer", None)
    return isinstance(buffer, LoopBoundBuffer) and isinstance(buffer.message_event, LoopEvent)
