"""viser's buffers are woken on their own loop's thread, whoever pushes (server.console.wakeups)."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator

import pytest
from websockets.sync.client import connect as ws_connect

from server.console.door import DOOR_HEADER, start_viser
from server.console.wakeups import LoopBoundBuffer, LoopEvent, installed_on
from tests.viser_wire import SUBPROTOCOL, camera_message, gui_messages

WAKE_TIMEOUT_S = 5.0
"""How long a waiter may take to wake once its loop runs again [s] (a busy, shared VM)."""


def _set_from_another_thread_while_the_loop_is_held(event: asyncio.Event, loop: asyncio.AbstractEventLoop) -> bool:
    """Hold ``loop`` in a callback, call ``event.set()`` from this thread meanwhile, and say
    whether the set already took effect there (the waiters' futures resolved off their loop)."""
    held, release = threading.Event(), threading.Event()
    loop.call_soon_threadsafe(lambda: (held.set(), release.wait(WAKE_TIMEOUT_S)))
    assert held.wait(WAKE_TIMEOUT_S)
    event.set()
    took_effect_here = event.is_set()
    release.set()
    return took_effect_here


@pytest.fixture
def running_loop() -> Iterator[asyncio.AbstractEventLoop]:
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        yield loop
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(WAKE_TIMEOUT_S)
        loop.close()


def test_a_set_from_another_thread_is_done_on_the_loop_and_wakes_the_waiter(
    running_loop: asyncio.AbstractEventLoop,
) -> None:
    event = LoopEvent(running_loop)
    waiting = asyncio.run_coroutine_threadsafe(event.wait(), running_loop)
    time.sleep(0.05)  # the waiter is parked in the event's deque
    assert not _set_from_another_thread_while_the_loop_is_held(event, running_loop)
    assert waiting.result(WAKE_TIMEOUT_S) is True
    assert event.is_set()


def test_a_plain_asyncio_event_is_set_on_the_callers_thread(running_loop: asyncio.AbstractEventLoop) -> None:
    # Why LoopEvent exists: asyncio's own Event walks its waiters on whatever thread calls set().
    event = asyncio.Event()
    waiting = asyncio.run_coroutine_threadsafe(event.wait(), running_loop)
    time.sleep(0.05)
    assert _set_from_another_thread_while_the_loop_is_held(event, running_loop)
    waiting.result(WAKE_TIMEOUT_S)


def test_a_set_after_the_loop_closed_is_quiet() -> None:
    loop = asyncio.new_event_loop()
    event = LoopEvent(loop)
    loop.close()
    event.set()  # the server stopped: nothing to wake, and no error
    assert not event.is_set()


def test_viser_builds_loop_bound_buffers_for_the_server_and_every_client() -> None:
    server, upstream = start_viser("127.0.0.1", 0, verbose=False)
    try:
        assert installed_on(server)
        headers = {DOOR_HEADER: upstream.secret}
        with ws_connect(
            f"ws://127.0.0.1:{upstream.port}", subprotocols=[SUBPROTOCOL], additional_headers=headers
        ) as ws:  # type: ignore[list-item]
            ws.send(camera_message())
            deadline = time.monotonic() + WAKE_TIMEOUT_S
            while not server.get_clients() and time.monotonic() < deadline:
                time.sleep(0.02)
            (client,) = server.get_clients().values()
            states = server._websock_server._client_state_from_id
            buffer = states[client.client_id].message_buffer
            assert isinstance(buffer, LoopBoundBuffer)
            assert isinstance(buffer.message_event, LoopEvent)
            # A push from this (foreign) thread reaches the client: the wake-up went through the loop.
            client.gui.add_markdown("pushed from the test's thread")
            deadline = time.monotonic() + WAKE_TIMEOUT_S
            while True:
                frame = ws.recv(timeout=max(0.0, deadline - time.monotonic()))
                assert isinstance(frame, bytes)
                if any("pushed from the test" in str(m) for m in gui_messages(frame)):
                    break
    finally:
        server.stop()
