"""A lean HTTP/1.1 GET client for load generation: keep-alive connections over asyncio streams.

Why not httpx for the load: at 200 requests/s httpx's async client spent most of a core of this
2-core machine on its own bookkeeping, so the benchmark measured its client as much as the
server (and starved the server of CPU).  A GET over a kept-alive connection needs little more
than one write and two reads; this does that and nothing else (no redirects, no TLS, no
cookies), and it is only used against our own server on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import contextlib


class ProbeError(Exception):
    """The server closed the connection or sent a response this client cannot read."""


class _Connection:
    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader = reader
        self.writer = writer

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.writer.close()


class GetPool:
    """Up to ``size`` kept-alive connections to ``host:port``; :meth:`get` borrows one per request."""

    def __init__(self, host: str, port: int, size: int) -> None:
        self.host = host
        self.port = port
        self.size = size
        self._idle: list[_Connection] = []
        self._open = 0
        self._freed = asyncio.Condition()

    async def _borrow(self, fresh: bool = False) -> tuple[bool, _Connection]:
        """(whether it was kept alive from an earlier request, a connection); ``fresh``: a new one."""
        async with self._freed:
            if fresh:
                # The idle ones are as old as the one that just turned out closed: drop them all.
                for conn in self._idle:
                    conn.close()
                self._open -= len(self._idle)
                self._idle.clear()
            while not self._idle and self._open >= self.size:
                await self._freed.wait()
            if self._idle:
                return True, self._idle.pop()
            self._open += 1
        try:
            reader, writer = await asyncio.open_connection(self.host, self.port)
        except OSError:
            await self._drop()
            raise
        return False, _Connection(reader, writer)

    async def _give_back(self, conn: _Connection) -> None:
        async with self._freed:
            self._idle.append(conn)
            self._freed.notify()

    async def _drop(self, conn: _Connection | None = None) -> None:
        if conn is not None:
            conn.close()
        async with self._freed:
            self._open -= 1
            self._freed.notify()

    async def get(self, path: str) -> tuple[int, bytes]:
        """GET ``path``; (status code, body), the body read whole.  Raises OSError or ProbeError.

        A kept-alive connection the server has meanwhile closed (uvicorn closes idle ones after
        5 s) fails before any byte of a response: that request is sent again, once, on a new one.
        """
        for attempt in (0, 1):
            reused, conn = await self._borrow(fresh=attempt > 0)
            try:
                conn.writer.write(f"GET {path} HTTP/1.1\r\nHost: {self.host}:{self.port}\r\n\r\n".encode("ascii"))
                await conn.writer.drain()
                head = await conn.reader.readuntil(b"\r\n\r\n")
            except (OSError, asyncio.IncompleteReadError) as exc:
                await self._drop(conn)
                stale = reused and (isinstance(exc, OSError) or not exc.partial)
                if stale and attempt == 0:
                    continue
                raise ProbeError(f"GET {path}: {exc!r}") from exc
            except BaseException:
                await self._drop(conn)
                raise
            return await self._finish(conn, path, head)
        raise AssertionError("unreachable: the second attempt returns or raises")

    async def _finish(self, conn: _Connection, path: str, head: bytes) -> tuple[int, bytes]:
        try:
            status, length, chunked, closing = _parse_head(head)
            body = await (_read_chunked(conn.reader) if chunked else conn.reader.readexactly(length))
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, ProbeError, ValueError) as exc:
            await self._drop(conn)
            raise ProbeError(f"GET {path}: {exc!r}") from exc
        except BaseException:
            await self._drop(conn)  # cancelled mid-response: the connection is in an unknown state
            raise
        if closing:
            await self._drop(conn)
        else:
            await self._give_back(conn)
        return status, body

    async def close(self) -> None:
        async with self._freed:
            for conn in self._idle:
                conn.close()
            self._open -= len(self._idle)
            self._idle.clear()


def _parse_head(head: bytes) -> tuple[int, int, bool, bool]:
    """Status, Content-Length, whether chunked, whether the server closes the connection."""
    lines = head.decode("latin-1").split("\r\n")
    parts = lines[0].split(" ", 2)
    if len(parts) < 2 or not parts[0].startswith("HTTP/1."):
        raise ProbeError(f"bad status line {lines[0]!r}")
    headers = {}
    for line in lines[1:]:
        if ":" in line:
            name, value = line.split(":", 1)
            headers[name.strip().lower()] = value.strip()
    chunked = "chunked" in headers.get("transfer-encoding", "").lower()
    if not chunked and "content-length" not in headers:
        raise ProbeError("response has neither Content-Length nor chunked encoding")
    length = 0 if chunked else int(headers["content-length"])
    return int(parts[1]), length, chunked, headers.get("connection", "").lower() == "close"


async def _read_chunked(reader: asyncio.StreamReader) -> bytes:
    out = bytearray()
    while True:
        size_line = await reader.readuntil(b"\r\n")
        size = int(size_line.split(b";", 1)[0].strip(), 16)
        if size == 0:
            await reader.readuntil(b"\r\n")  # no trailers are sent by uvicorn: just the final CRLF
            return bytes(out)
        out += await reader.readexactly(size)
        await reader.readexactly(2)
