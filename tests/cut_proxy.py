"""A TCP forwarder on 127.0.0.1 whose open connections can all be cut at once: a network blip
between a browser and the server, with both ends real.

The browser talks to the forwarder's port as if it were the server's (the same host, so the
session cookie and the Origin check hold); :meth:`CutProxy.cut` aborts every connection open
through it, both ways, as a dropped link does, and keeps listening for the reconnects.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Iterator

READ_BYTES = 65536


class CutProxy:
    """Forwards ``127.0.0.1:port`` to ``127.0.0.1:target_port`` (in a thread of its own)."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self._loop = asyncio.new_event_loop()
        self._transports: set[asyncio.BaseTransport] = set()
        self.cuts = 0
        self._down_until = 0.0
        ready = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(ready,), daemon=True, name="cut-proxy")
        self._thread.start()
        assert ready.wait(10.0), "the cut proxy did not start"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _run(self, ready: threading.Event) -> None:
        asyncio.set_event_loop(self._loop)
        server = self._loop.run_until_complete(asyncio.start_server(self._pair, "127.0.0.1", 0))
        self.port: int = server.sockets[0].getsockname()[1]
        ready.set()
        self._loop.run_forever()
        server.close()
        pending = asyncio.all_tasks(self._loop)
        for task in pending:
            task.cancel()
        self._loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
        self._loop.close()

    async def _pair(self, client_reader: asyncio.StreamReader, client_writer: asyncio.StreamWriter) -> None:
        if time.monotonic() < self._down_until:
            client_writer.transport.abort()  # type: ignore[attr-defined]  # the link is still down
            return
        try:
            server_reader, server_writer = await asyncio.open_connection("127.0.0.1", self.target_port)
        except OSError:
            client_writer.close()
            return
        transports = (client_writer.transport, server_writer.transport)
        self._transports.update(transports)

        async def pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            with contextlib.suppress(OSError, asyncio.IncompleteReadError):
                while data := await reader.read(READ_BYTES):
                    writer.write(data)
                    await writer.drain()
            with contextlib.suppress(OSError, RuntimeError):
                writer.write_eof()

        try:
            await asyncio.gather(pump(client_reader, server_writer), pump(server_reader, client_writer))
        finally:
            for transport in transports:
                self._transports.discard(transport)
                transport.close()

    def cut(self, down_s: float = 0.0) -> int:
        """Abort every open connection (a reset, both ways), and every new one for ``down_s`` [s]
        (the link stays down that long); how many connections were open."""
        self._down_until = time.monotonic() + down_s
        done = threading.Event()
        count = [0]

        def abort_all() -> None:
            count[0] = len(self._transports)
            for transport in list(self._transports):
                transport.abort()  # type: ignore[attr-defined]
            self._transports.clear()
            done.set()

        self._loop.call_soon_threadsafe(abort_all)
        assert done.wait(5.0)
        self.cuts += 1
        return count[0] // 2

    def close(self) -> None:
        self.cut()
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)


@contextlib.contextmanager
def cut_proxy(target_port: int) -> Iterator[CutProxy]:
    proxy = CutProxy(target_port)
    try:
        yield proxy
    finally:
        proxy.close()
