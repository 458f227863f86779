"""WebSockets through the API's port live as long as their page, however long they are quiet.

A console's socket sends nothing while the operator reads the screen, and the scene sends
nothing to a socket whose client has not been counted yet; before the fix, the state server took
such a socket, quiet for longer than its keep-alive time, for an idle HTTP connection and sent
its next frame to a fresh API connection as a request (the client got close code 1002 and the
log "Invalid HTTP request received").  Each socket here is opened, left without a client message
for ``quiet_s``, then sent one message that needs an answer from the far end (after 10 s; after
a minute and more; after five minutes and more, marked slow):

- ``/viser``: the first camera message, after which viser counts the client as connected and the
  console sends this socket alone its watcher note; nothing else sends that note, so it arriving
  proves the message reached viser through every hop (state server, API, relay);
- ``/api/telemetry/ws``: a subscription, answered ``{"subscribed": ...}``.

Through both doors: the state server on the public port (the default), and uvicorn itself
(``--no-state-server``).  The two viser sockets of one server are quiet one after the other: a
client counted by viser makes the console publish to every socket, which would keep the next one
from being quiet.  The two servers and the telemetry sockets run side by side.

The longer quiets end 8 s after a whole multiple of 20 s: uvicorn pings each WebSocket every
:data:`UVICORN_PING_S`, and a ping passing through the state server had made the broken pipe
look busy, so a message sent right after a ping (at 60 s sharp) got through by luck.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from websockets.asyncio.client import ClientConnection, connect

from tests.service_harness import Server, write_config
from tests.viser_wire import SUBPROTOCOL, camera_message, gui_messages

DOORS = {"state server": (), "uvicorn alone": ("--no-state-server",)}
"""The public port's two servers: the state server in front of uvicorn, and uvicorn on the port."""
ANSWER_TIMEOUT_S = 10.0
"""How long the answer to the message sent after the quiet may take [s] (a busy, shared VM)."""
UVICORN_PING_S = 20.0
"""uvicorn's default ``ws_ping_interval`` [s] (``serve`` keeps it)."""
MINUTE_QUIET_S = 3 * UVICORN_PING_S + 8.0
"""A minute and more of quiet, ending 8 s after a ping [s]."""
FIVE_MINUTES_QUIET_S = 15 * UVICORN_PING_S + 8.0
"""Five minutes and more of quiet, ending 8 s after a ping [s]."""
WATCHER_NOTE_MARK = "**Watching**"
"""Text of the note the console sends a watcher's client when viser counts it as connected."""


@dataclass
class _Socket:
    """One socket's frames as they arrive, stamped (monotonic [s])."""

    ws: ClientConnection
    frames: list[tuple[float, bytes | str]] = field(default_factory=list)

    async def drain(self) -> None:
        async for frame in self.ws:
            self.frames.append((time.monotonic(), frame))

    def since(self, t: float) -> list[bytes | str]:
        return [frame for at, frame in self.frames if at >= t]


async def _quiet_then_answered(url: str, origin: str, quiet_s: float, viser: bool) -> str | None:
    """Open ``url``, send nothing for ``quiet_s`` [s], then one message: None if it is answered,
    else what went wrong."""
    kw = {"subprotocols": [SUBPROTOCOL]} if viser else {}
    async with connect(url, origin=origin, compression=None, max_size=None, open_timeout=10.0, **kw) as ws:  # type: ignore[arg-type]
        sock = _Socket(ws)
        draining = asyncio.create_task(sock.drain())
        await asyncio.sleep(quiet_s)
        if draining.done():
            return f"closed while quiet: code {ws.close_code} {ws.close_reason!r}"
        sent_at = time.monotonic()
        await ws.send(camera_message() if viser else json.dumps({"rate_hz": 5}))
        deadline = sent_at + ANSWER_TIMEOUT_S
        while time.monotonic() < deadline and not draining.done():
            if any(_is_answer(frame, viser) for frame in sock.since(sent_at)):
                draining.cancel()
                return None
            await asyncio.sleep(0.05)
        draining.cancel()
        return f"no answer within {ANSWER_TIMEOUT_S:g} s (close code {ws.close_code} {ws.close_reason!r})"


def _is_answer(frame: bytes | str, viser: bool) -> bool:
    if viser:
        return isinstance(frame, bytes) and any(WATCHER_NOTE_MARK in str(m) for m in gui_messages(frame))
    return isinstance(frame, str) and "subscribed" in json.loads(frame)


async def _one_door(server: Server, quiets_s: tuple[float, ...]) -> dict[str, str | None]:
    """Every socket of one server: viser's one after another, telemetry's side by side."""
    base = f"127.0.0.1:{server.port}"
    origin = f"http://{base}"

    async def viser_in_turn() -> dict[str, str | None]:
        return {
            f"/viser quiet {q:g} s": await _quiet_then_answered(f"ws://{base}/viser", origin, q, viser=True)
            for q in quiets_s
        }

    async def telemetry(q: float) -> tuple[str, str | None]:
        return f"telemetry quiet {q:g} s", await _quiet_then_answered(
            f"ws://{base}/api/telemetry/ws", origin, q, viser=False
        )

    viser_results, *telemetry_results = await asyncio.gather(viser_in_turn(), *(telemetry(q) for q in quiets_s))
    return {**viser_results, **dict(telemetry_results)}


def _check(servers: dict[str, Server], quiets_s: tuple[float, ...]) -> None:
    async def everything() -> list[dict[str, str | None]]:
        return await asyncio.gather(*(_one_door(server, quiets_s) for server in servers.values()))

    results = asyncio.run(everything())
    failures = {
        f"{door}: {what}": why
        for door, by_socket in zip(servers, results, strict=True)
        for what, why in by_socket.items()
        if why is not None
    }
    assert not failures, failures
    for door, server in servers.items():
        assert "Invalid HTTP request" not in server.read_log(), door


@pytest.fixture(scope="module")
def servers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Server]]:
    """One console-enabled server behind each door, started side by side."""

    def start(door: str) -> Server:
        folder: Path = tmp_path_factory.mktemp(door.replace(" ", "-"))
        return Server(write_config(folder, server={"data_dir": "data"}), extra_args=DOORS[door])

    with concurrent.futures.ThreadPoolExecutor(len(DOORS)) as pool:
        started = {door: pool.submit(start, door) for door in DOORS}
        running: dict[str, Server] = {}
        try:
            for door, future in started.items():
                running[door] = future.result()
            yield running
        finally:
            for server in running.values():
                server.stop()


def test_sockets_quiet_for_10_s_and_a_minute_are_answered(servers: dict[str, Server]) -> None:
    _check(servers, (10.0, MINUTE_QUIET_S))


@pytest.mark.slow
def test_sockets_quiet_for_five_minutes_are_answered(servers: dict[str, Server]) -> None:
    _check(servers, (FIVE_MINUTES_QUIET_S,))
