"""The state server: a process of its own on the API's port that answers ``GET /api/state`` itself.

Why: measured under the service bench's load (200 requests/s over six endpoints), ``/api/state``
took 0.6 ms in its handler but 40-80 ms at p99 from the client, waiting for the API
interpreter's event loop and GIL behind the heavy endpoints; the same load with ``/api/state``
sent to a separate small process gave 5.3 ms p99.  So this process owns the public port: it reads
each request's head, answers ``GET /api/state`` from the loop's shared memory (the same document,
rendered by the same code, as the API's route: :mod:`server.api.state_doc`), and passes every
other request, byte for byte, to the API (uvicorn on a Unix socket in a private folder).

It stays out of the way of everything else:

- a request is answered here only if the connection has no answer of the API's still to come
  (the API's answers are parsed only to count them), so answers never change order;
- anything it does not read to the end (a chunked body, an upgrade to a WebSocket, ``HEAD``,
  ``Expect``, a head above the size limit, a head it cannot parse) turns the connection into a
  plain byte pipe to the API for the rest of its life, and the API's edge
  (:mod:`server.api.edge`) refuses what it always refused, as it always did;
- the API learns the client's address from a first line only this process writes
  (``ARCSYNC-PEER``), so the audit log names the client as before;
- the connection count and the head timeout are enforced here with the edge's own answers (a
  connection that never sends a request never reaches the API); bodies and their limits are the
  API's;
- no request is dropped by a timer: the head timeout runs only while a head is incomplete (never
  while the API answers), an idle client connection is closed only with no byte of a next
  request received (and :data:`IDLE_GRACE_S` after the keep-alive time, so a client that keeps it
  that long never sends as it closes), and uvicorn keeps this process's idle connections
  :data:`~server.api.state_process.BACKEND_KEEP_ALIVE_MARGIN_S` longer than this process reuses them;
- a connection that became a pipe is held to no timer of this process at all: a WebSocket quiet
  for minutes (the console's, with the machine at rest) lives until one side closes it.

The process exits when its parent (the API process) is gone.
"""

from __future__ import annotations

import asyncio
import contextlib
import email.utils
import errno
import json
import logging
import os
import signal
import socket
import sys
import time
from collections.abc import Iterator
from http import HTTPStatus
from multiprocessing import resource_tracker
from pathlib import Path

import httptools

from server.api.http_wire import CountingReader, RequestHead, parse_head, refusal, token_param
from server.api.refusals import http_status
from server.api.security_headers import DEFAULT_HEADERS
from server.api.state_doc import render_json, state_document
from server.api.state_process import StateServerSpec
from server.loop.shared import SharedSnapshot, StatusBlock, attach_ring
from server.service.errors import ServiceError
from server.service.loop_view import LoopView
from server.service.retention import RetentionPolicy

log = logging.getLogger("arcsync.state_server")


def _backend_gone(task: asyncio.Task[None]) -> bool:
    """Whether a finished request reader ended on a write to an API connection that had closed."""
    if task.cancelled():
        return False
    return isinstance(task.exception(), ConnectionError | BrokenPipeError)


PEER_PREFIX = b"ARCSYNC-PEER "
"""The first line of every connection this process opens to the API: ``ARCSYNC-PEER host port``."""
READ_BYTES = 65536
"""Bytes read from a socket at a time."""
API_START_S = 60.0
"""How long a request for the API waits for it to listen [s]: the state server listens from
``serve``'s start, and a request for the API waits (as long as the harness's
``STARTUP_TIMEOUT_S``), not refused, while the API imports and starts."""
API_POLL_S = 0.02
"""How often, until the API listens, one task looks whether its socket is there [s]."""
CONNECT_ATTEMPTS_S = 5.0
"""How long a connection to the API is retried once its socket is there [s] (between bind and
listen it refuses)."""
LINGER_S = 1.0
"""After the API closed a connection, what the client still sends is read and dropped this long [s] ..."""
LINGER_MAX_BYTES = 64 << 20
"""... up to this much [bytes]: a client that keeps sending past it (a flood) is cut off.  Not
less: over loopback a client streams a MiB in a millisecond, and a close while it still sends
is a reset that discards the answer it has not read yet (seen with 1 MiB under load)."""
IDLE_GRACE_S = 1.0
"""An idle client connection is closed this long after the keep-alive time, not at it [s].  A
client that keeps connections for the keep-alive time (httpx's default expiry is uvicorn's
default 5 s) then never sends on one the same moment it is closed here: the request would be
lost, as the client has no answer to say whether it was seen."""
SETTLE_POLL_S = 0.005
"""How often a closing connection checks whether the API has finished its last answer [s]."""
PARENT_CHECK_S = 1.0
"""How often the process checks that its parent is still there [s]."""
BIND_RETRY_S = 3.0
"""How long a port in use is retried at the start [s]: after a ``kill -9`` of the API, the old
state server holds the port until it sees its parent gone (within :data:`PARENT_CHECK_S`), and
this one now binds within a second of ``serve``'s start."""


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text(encoding="ascii").rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return False
    return bool(fields) and fields[0] not in ("Z", "X")


class _Responses:
    """Counts the API's complete answers on one backend connection (httptools' callbacks)."""

    def __init__(self, link: _Link) -> None:
        self.link = link
        self.parser: httptools.HttpResponseParser | None = None
        self.closing = False
        """The last complete answer closes the connection (``Connection: close``)."""

    def on_message_complete(self) -> None:
        self.link.outstanding = max(0, self.link.outstanding - 1)
        if self.parser is not None and not self.parser.should_keep_alive():
            self.closing = True


class _Link:
    """One client connection: its own stream, and a connection to the API opened when needed."""

    def __init__(self, server: StateServer, reader: CountingReader, writer: asyncio.StreamWriter) -> None:
        self.server = server
        self.reader = reader
        self.writer = writer
        self.outstanding = 0
        """Requests passed to the API whose answer has not ended."""
        self.raw = False
        """Every byte goes to the API as it comes (see the module docstring)."""
        self.piping = False
        """Raw bytes have gone to the API's connection: the rest must follow on it, never a new one."""
        self.backend: asyncio.StreamWriter | None = None
        self.backend_used = 0.0
        self.pump: asyncio.Task[None] | None = None
        self.done = asyncio.Event()

    async def _backend(self) -> asyncio.StreamWriter:
        """The connection to the API, (re)opened if there is none or it has been idle too long.
        A pipe's connection (``raw``) is never replaced: it is no HTTP connection any more, and
        it lives until one side closes it, however long it is quiet."""
        idle_s = time.monotonic() - self.backend_used
        if self.backend is not None and not self.raw and self.outstanding == 0 and idle_s > self.server.keep_alive_s:
            # uvicorn closes an idle connection BACKEND_KEEP_ALIVE_MARGIN_S (state_process) later than this: a
            # request passed on as it closes would get no answer.  (Asked before a new request is
            # counted in ``outstanding``, or this check could never hold.)
            self._drop_backend()
        if self.backend is None:
            await asyncio.wait_for(self.server.api_listening.wait(), API_START_S)
            deadline = time.monotonic() + CONNECT_ATTEMPTS_S
            while True:
                try:
                    reader, writer = await asyncio.open_unix_connection(self.server.spec.backend_path)
                    break
                except (FileNotFoundError, ConnectionRefusedError):
                    if time.monotonic() > deadline:
                        raise
                    await asyncio.sleep(0.05)
            peer = self.writer.get_extra_info("peername") or ("unknown", 0)
            local = self.writer.get_extra_info("sockname") or (self.server.spec.host, self.server.spec.port)
            writer.write(PEER_PREFIX + f"{peer[0]} {peer[1]} {local[0]} {local[1]}\r\n".encode("ascii"))
            self.backend = writer
            self.pump = asyncio.create_task(self._answers(reader, writer))
        self.backend_used = time.monotonic()
        return self.backend

    def _drop_backend(self) -> None:
        if self.pump is not None:
            self.pump.cancel()
            self.pump = None
        if self.backend is not None:
            self.backend.close()
            self.backend = None

    async def _answers(self, reader: asyncio.StreamReader, backend: asyncio.StreamWriter) -> None:
        """Copy the API's answers to the client, counting them; the API closing mid-answer closes both."""
        answers = _Responses(self)
        parser = httptools.HttpResponseParser(answers)
        answers.parser = parser
        counting = True
        try:
            while True:
                data = await reader.read(READ_BYTES)
                if not data:
                    break
                if counting:
                    try:
                        parser.feed_data(data)
                    except httptools.HttpParserUpgrade:
                        self.raw, counting = True, False  # 101: a WebSocket from here on
                    except httptools.HttpParserError:
                        self.raw, counting = True, False
                self.writer.write(data)
                self.backend_used = time.monotonic()
                await self.writer.drain()
                if answers.closing and self.outstanding == 0:
                    break  # the API closes after this answer: so does the client's connection
        except (OSError, asyncio.IncompleteReadError):
            pass
        if self.backend is backend:
            self.backend = None
            self.pump = None
        backend.close()
        if self.outstanding > 0 or self.raw or answers.closing:
            self.done.set()  # the API ended an answer (or a pipe) by closing: so does the client's connection

    async def run(self) -> None:
        reading = asyncio.create_task(self._requests())
        closing = asyncio.create_task(self.done.wait())
        try:
            await asyncio.wait({reading, closing}, return_when=asyncio.FIRST_COMPLETED)
            if reading.done() and not closing.done() and _backend_gone(reading):
                # Passing the client's bytes on failed: the API has closed its end, typically
                # right after an answer that ends the connection (a 431 for a head too large, a
                # 413) while the client was still sending.  That answer may still be on its way
                # through _answers: let it arrive before choosing how to close.
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(asyncio.shield(closing), LINGER_S)
        finally:
            for task in (reading, closing):
                task.cancel()
            # A failed connection to the API, a reset by the client: the connection ends either way.
            with contextlib.suppress(BaseException):
                await reading
            with contextlib.suppress(BaseException):
                await self.writer.drain()
            self._drop_backend()
            if self.done.is_set():
                await self._linger()
            self.writer.close()

    async def _linger(self) -> None:
        """The API closed while the client may still be sending (a 413 before a body it will not
        read): end our side, and read and drop what still comes for up to LINGER_S and
        LINGER_MAX_BYTES before closing, or the client's unread bytes turn the close into a reset
        that can destroy the answer."""
        with contextlib.suppress(BaseException):
            if self.writer.can_write_eof() and not self.writer.is_closing():
                self.writer.write_eof()
                deadline = time.monotonic() + LINGER_S
                dropped = 0
                while (left := deadline - time.monotonic()) > 0 and dropped < LINGER_MAX_BYTES:
                    data = await asyncio.wait_for(self.reader.read(READ_BYTES), left)
                    if not data:
                        break
                    dropped += len(data)

    async def _read_head(self, deadline: float) -> bytes:
        """The next bytes of a request's head; TimeoutError at ``deadline`` (monotonic [s]).  A
        read cut off by the deadline leaves what it had not taken in the reader."""
        return await asyncio.wait_for(self.reader.read(READ_BYTES), max(0.0, deadline - time.monotonic()))

    async def _read_idle(self) -> bytes | None:
        """The first bytes of the next request on a connection that owes and is owed nothing, or
        None once it has been idle ``keep_alive_s + IDLE_GRACE_S``: then it is closed here.

        A byte that has arrived always wins over the timer: the read is never cancelled with
        bytes received (they would be dropped with the connection, a request sent and never
        answered), and the close is decided and done in one step, with no wait in between.
        """
        reading = asyncio.ensure_future(self.reader.read(READ_BYTES))
        try:
            await asyncio.wait({reading}, timeout=self.server.keep_alive_s + IDLE_GRACE_S)
        except asyncio.CancelledError:
            reading.cancel()
            raise
        if reading.done() or self.reader.unread > 0 or self.reader.at_eof():
            return await reading
        reading.cancel()
        self.writer.close()
        return None

    async def _forward(self, data: bytes, *, fresh: bool = True) -> None:
        """Pass ``data`` to the API; ``fresh``: not part of a request already begun there, so it may
        open a connection to it (the rest of a request, a body or a pipe, must go where its head went)."""
        if fresh:
            backend = await self._backend()
        elif self.backend is None:
            raise ConnectionResetError("the API closed the connection in the middle of a request")
        else:
            # A body, or a pipe's next bytes: never through _backend(), whose keep-alive logic
            # would take a WebSocket quiet for longer than the keep-alive time for an idle HTTP
            # connection, and send its next frame to a new API connection as a request.
            backend = self.backend
        backend.write(data)
        await backend.drain()

    async def _forward_head(self, head: bytes) -> None:
        """Pass a request's head to the API, which then owes one more answer."""
        backend = await self._backend()  # before the count: an idle connection may be replaced
        self.outstanding += 1
        backend.write(head)
        await backend.drain()

    async def _requests(self) -> None:
        """Read requests: answer ``GET /api/state`` here when the API owes no answer, pass the rest on."""
        limits = self.server
        buf = bytearray()
        # When the head now being read must be complete: from the connection's opening, or from
        # the first byte of a next request; None between requests (no byte of the next one yet).
        head_deadline: float | None = time.monotonic() + limits.header_timeout_s
        while True:
            if self.raw:
                if buf:
                    await self._forward(bytes(buf), fresh=not self.piping)
                    self.piping = True
                    buf.clear()
                data = await self.reader.read(READ_BYTES)
                if not data:
                    await self._end_of_client()
                    return
                await self._forward(data, fresh=not self.piping)
                self.piping = True
                continue
            end = buf.find(b"\r\n\r\n")
            if end < 0:
                if len(buf) > limits.max_header_bytes:
                    if self.outstanding == 0:
                        # Refused here, with the edge's own answer, as the head timeout is: passed
                        # on, the API's 431 raced its own close of the socket and could be lost.
                        await self._head_too_large()
                        return
                    self.raw = True  # behind an answer still owed: the API's edge answers 431
                    continue
                if head_deadline is None:
                    # Between requests: the API's answers take as long as they take; with none
                    # owed, closed quietly after the keep-alive time, as uvicorn does.
                    if self.outstanding:
                        data = await self.reader.read(READ_BYTES)
                    else:
                        idle = await self._read_idle()
                        if idle is None:
                            return
                        data = idle
                    head_deadline = time.monotonic() + limits.header_timeout_s
                else:
                    try:
                        data = await self._read_head(head_deadline)
                    except TimeoutError:
                        if self.outstanding:
                            # Behind an answer still owed: the API's edge times this head out, after it.
                            self.raw = True
                            continue
                        detail = f"headers: not complete within {limits.header_timeout_s:g} s, the limit"
                        self.writer.write(refusal(408, detail))
                        return
                if not data:
                    if buf:
                        await self._forward(bytes(buf))
                    await self._end_of_client()
                    return
                buf += data
                continue
            head = bytes(buf[: end + 4])
            del buf[: end + 4]
            if len(head) > limits.max_header_bytes and self.outstanding == 0:
                # As for a head still incomplete past the limit: a whole head in one read is held
                # to the limit too (it was passed on, and the API's edge accepted it).
                await self._head_too_large()
                return
            request = parse_head(head)
            if request is not None and await self._answer_here(request, head):
                if not request.keep_alive:
                    return
                head_deadline = time.monotonic() + limits.header_timeout_s if buf else None
                continue
            if (
                request is not None
                and request.simple
                and request.content_length > limits.max_body_bytes
                and self.outstanding == 0
            ):
                # A declared body above the limit: refused here with the edge's own answer.  Passed
                # on, the API's 413 raced the body still streaming behind it and was lost one time
                # in six (the client saw the connection end with no answer).
                detail = f"body: {request.content_length} bytes is above the limit of {limits.max_body_bytes} bytes"
                self.writer.write(refusal(413, detail))
                await self.writer.drain()
                self.done.set()  # the client is still sending its body: linger, then close
                return
            await self._forward_head(head)
            if request is None or not request.simple or len(head) > limits.max_header_bytes:
                self.raw = self.piping = True  # the rest goes where this head went
                continue
            await self._pass_body(request.content_length, buf)
            # Only now does what is left begin the next request: a deadline set at the end of the
            # head ran while the API answered, and cut off every answer slower than the head
            # timeout whose body had come in the head's read (an 18 s identify, under load).
            head_deadline = time.monotonic() + limits.header_timeout_s if buf else None
            if not request.keep_alive:
                await self._end_of_client()  # the API answers, then closes; the client's connection too
                return

    async def _head_too_large(self) -> None:
        """Refuse a head above the limit with the edge's own answer; the connection then ends."""
        limit = self.server.max_header_bytes
        self.writer.write(refusal(431, f"headers: more than {limit} bytes (request line and headers), the limit"))
        await self.writer.drain()
        self.done.set()  # the client is likely still sending: linger, then close

    async def _pass_body(self, length: int, buf: bytearray) -> None:
        """Pass a body of ``length`` bytes to the API: what is buffered first, then from the client."""
        take = min(length, len(buf))
        if take:
            await self._forward(bytes(buf[:take]), fresh=False)
            del buf[:take]
        left = length - take
        while left > 0:
            data = await self.reader.read(min(READ_BYTES, left))
            if not data:
                return
            await self._forward(data, fresh=False)
            left -= len(data)

    async def _answer_here(self, request: RequestHead, head: bytes) -> bool:
        """Answer ``GET /api/state`` from shared memory if nothing of the API's is still to come."""
        if not (
            request.simple
            and request.method == "GET"
            and request.path == "/api/state"
            and request.content_length == 0
            and token_param(request.query) is None  # the API refuses a token in a query (400)
            and self.outstanding == 0
            and len(head) <= self.server.max_header_bytes
            and head.count(b"\r\n") - 2 <= self.server.max_header_count
        ):
            return False
        status = 200
        try:
            body = render_json(state_document(self.server.view))
        except ServiceError as exc:
            # Before the loop's first row: the API's own refusal (503), answered here too.  Passed
            # on, it waited for the API to listen, which at serve's start is seconds after the
            # loop has a row (this process starts beside the loop, before the API's imports).
            status = http_status(exc.reason)
            body = json.dumps({"detail": exc.detail}, ensure_ascii=False, separators=(",", ":")).encode()
        except Exception:  # anything else is the API's to answer, as it always has been
            return False
        self.writer.write(self.server.response(body, request.keep_alive, status))
        await self.writer.drain()
        return True

    async def _end_of_client(self) -> None:
        """The client sent its last byte (or asked to close): let the API finish what it owes."""
        if self.raw:
            # A pipe (a WebSocket, say): tell the API the client is gone, and end when it closes.
            if self.backend is not None:
                with contextlib.suppress(OSError, RuntimeError):
                    self.backend.write_eof()
            await self.done.wait()
            return
        while self.outstanding > 0 and not self.done.is_set():
            await asyncio.sleep(SETTLE_POLL_S)


class StateServer:
    """Accepts the API's public connections (see the module docstring)."""

    def __init__(self, spec: StateServerSpec) -> None:
        self.spec = spec
        self.max_header_bytes = spec.max_header_bytes
        self.max_header_count = spec.max_header_count
        self.max_body_bytes = spec.max_body_bytes
        self.header_timeout_s = spec.header_timeout_s
        self.keep_alive_s = spec.keep_alive_s
        self.max_connections = spec.max_connections
        with _untracked_shared_memory():
            self.view = LoopView(
                spec.hal_kind,
                spec.stall_timeout_s,
                spec.sample_period_s,
                Path(spec.data_dir),
                RetentionPolicy(spec.retention_days, spec.max_trace_mb, spec.min_free_disk_mb),
                attach_ring(spec.ring_name),
                StatusBlock(spec.status_name),
                SharedSnapshot(spec.snapshot_name),
                lambda: pid_alive(spec.loop_pid),
            )
        self.links: set[_Link] = set()
        self._date = (0, b"")
        self.api_listening = asyncio.Event()
        """Set once the API's socket is there (one watcher, not a retry loop per waiting request)."""

    def response(self, body: bytes, keep_alive: bool, status: int = 200) -> bytes:
        """An answer of ``body`` (JSON) with the headers the API sends (uvicorn's, then the app's)."""
        now = int(time.time())
        if self._date[0] != now:
            self._date = (now, email.utils.formatdate(now, usegmt=True).encode("ascii"))
        head = [
            f"HTTP/1.1 {status} {HTTPStatus(status).phrase}".encode("ascii"),
            b"date: " + self._date[1],
            b"server: uvicorn",
            b"content-length: " + str(len(body)).encode("ascii"),
            b"content-type: application/json",
            *(name + b": " + value for name, value in DEFAULT_HEADERS),
        ]
        if not keep_alive:
            head.append(b"connection: close")
        return b"\r\n".join(head) + b"\r\n\r\n" + body

    async def serve(self, sock: socket.socket) -> None:
        loop = asyncio.get_running_loop()

        def connection() -> asyncio.StreamReaderProtocol:
            # What asyncio.start_server builds, with a reader that counts what it has received.
            return asyncio.StreamReaderProtocol(CountingReader(READ_BYTES), self._accept)

        server = await loop.create_server(connection, sock=sock)
        watcher = asyncio.create_task(self._watch_api())
        async with server:
            while pid_alive(self.spec.parent_pid) and os.getppid() == self.spec.parent_pid:
                await asyncio.sleep(PARENT_CHECK_S)
        watcher.cancel()

    async def _watch_api(self) -> None:
        """Set :attr:`api_listening` once the API's Unix socket exists."""
        path = Path(self.spec.backend_path)
        while not path.exists():
            await asyncio.sleep(API_POLL_S)
        self.api_listening.set()

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        sock = writer.get_extra_info("socket")
        if sock is not None:
            # Without it an answer passed on in two writes (uvicorn writes head and body apart)
            # waited for the client's delayed ACK of the first: 20-45 ms a request, measured.
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if len(self.links) >= self.max_connections:
            detail = f"connections: {self.max_connections} are open, the limit; try again later"
            writer.write(refusal(503, detail))
            writer.close()
            return
        assert isinstance(reader, CountingReader)
        link = _Link(self, reader, writer)
        self.links.add(link)
        try:
            await link.run()
        except (OSError, asyncio.IncompleteReadError):
            pass
        finally:
            self.links.discard(link)


def bind(host: str, port: int) -> socket.socket:
    """The public listening socket (``SO_REUSEADDR``, as uvicorn binds)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(2048)
    sock.setblocking(False)
    return sock


def _bind_when_free(host: str, port: int) -> socket.socket:
    """:func:`bind`, retried while the port is in use for up to :data:`BIND_RETRY_S`."""
    deadline = time.monotonic() + BIND_RETRY_S
    while True:
        try:
            return bind(host, port)
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


@contextlib.contextmanager
def _untracked_shared_memory() -> Iterator[None]:
    """Attach shared memory without registering it with a resource tracker.  Python 3.11 registers
    every attach, and this process's own tracker (it is no multiprocessing child, so it has one of
    its own) would unlink the loop's blocks when this process exits, under the loop and the API
    that own them.  (3.13's ``track=False``, by hand.)"""
    register = resource_tracker.register
    resource_tracker.register = lambda name, rtype: None
    try:
        yield
    finally:
        resource_tracker.register = register


def state_server_main(spec: StateServerSpec, ready_fd: int) -> None:
    """The process: bind the port, say so on ``ready_fd`` (``ok`` or why not, one line), serve
    until the parent goes."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the terminal's Ctrl-C is the API's to handle; it stops us
    with os.fdopen(ready_fd, "w", encoding="utf-8") as ready:
        try:
            sock = _bind_when_free(spec.host, spec.port)
            server = StateServer(spec)
        except Exception as exc:
            why = f"{type(exc).__name__}: {exc}".replace("\n", " ")
            ready.write(why + "\n")
            return
        ready.write("ok\n")
    asyncio.run(server.serve(sock))


if __name__ == "__main__":
    # python -m server.api.state_server SPEC_JSON READY_FD (started by server.api.state_process)
    state_server_main(StateServerSpec.from_json(sys.argv[1]), int(sys.argv[2]))
