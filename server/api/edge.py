"""Request limits at the edge: uvicorn's httptools protocol with the bounds it lacks.

Measured on uvicorn 0.54.0 (httptools 0.9.0, h11 0.16.0), a bare app, one 64 MB header:
httptools read all of it in 3.5 s and answered 200 with the process at 98 MB (it concatenates
header bytes as they arrive: no bound at all); h11 stopped at its 16 KB incomplete-event bound
but answered 400, not 431.  Neither has a header-read timeout: uvicorn arms its keep-alive timer
only after a response, so a connection that never finishes its headers is held forever; its
``limit_concurrency`` answers 503 only after the headers (the socket is held meanwhile) and
would refuse an e-stop like anything else.  Bodies are flow-controlled (64 KB high water) but
nothing bounds their total: a chunked body is read as long as the app reads it.

So this module subclasses the httptools protocol (the parser the service has always used) and
adds, per connection:

- headers: the bytes from a request's first byte to the end of its headers, and their number,
  bounded: 431 and close.  The size is counted from the parser's own callbacks (the target, each
  name and value, with their line overhead), so one read holding a whole oversized head is
  refused as surely as many small ones; the bytes of a head not yet complete are also counted per
  chunk, so memory is bounded by the limit plus one read (256 KB);
- body: a Content-Length above the limit is refused at the end of the headers, before a byte of
  the body is read or the app is called; a chunked body is counted as it is parsed and refused
  the moment it passes the limit: 413 and close (the app, if already called, sees a disconnect);
- timeouts: ``header_timeout_s`` from a connection's opening, or from the first byte of a next
  request, to the end of the headers; ``body_timeout_s`` from there to the end of the body: 408
  and close (keep-alive idling stays uvicorn's ``timeout_keep_alive``);
- connections: beyond ``max_connections`` open at once a new one is answered 503 and closed at
  once, which frees its file descriptor (the e-stop keeps its own listener: server.estop.port).

Every refusal closes the connection: after an unread body the stream cannot be trusted.

On a Unix socket (under ``arcsync serve`` the API listens on one, behind the state server,
:mod:`server.api.state_server`) a connection's first line is ``ARCSYNC-PEER host port lhost
lport``: the client's address and the public one it reached, which the request then carries as
if it had come straight in.  Only the state server can connect there (a folder of mode 0700).
"""

from __future__ import annotations

import asyncio
import logging
import socket
from dataclasses import dataclass
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from server.api.http_wire import refusal

log = logging.getLogger("arcsync.edge")


@dataclass(frozen=True)
class EdgeLimits:
    """The bounds one HTTP connection is held to (``server.limits`` in the config)."""

    max_header_bytes: int
    max_header_count: int
    max_body_bytes: int
    header_timeout_s: float
    body_timeout_s: float
    max_connections: int


PEER_LINE_MAX_BYTES = 256
"""The ``ARCSYNC-PEER`` line of a Unix-socket connection is at most this long [bytes]."""

REQUEST_LINE_OVERHEAD = b"GET  HTTP/1.1\r\n"
"""What a request line adds to its target, at the least (the method counted as ``GET``)."""
HEADER_OVERHEAD = b": \r\n"
"""What a header line adds to its name and value."""

REFUSAL_LINGER_S = 1.0
"""How long a refused connection from the state server stays open, reading and dropping, after
the refusal [s] (see ``BoundedHttpToolsProtocol._refuse``)."""


class BoundedHttpToolsProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol held to :attr:`limits` (set on a subclass by :func:`protocol_class`)."""

    limits: EdgeLimits

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._refused = False
        self._awaiting_headers = True
        self._header_bytes = 0
        self._body_bytes = 0
        self._timer: asyncio.TimerHandle | None = None
        self._app_called = False  # the current request has been handed to the app
        self._peer_line: bytearray | None = None  # a Unix-socket connection's ARCSYNC-PEER line, until read
        self._head_size = 0  # the current request's head, as parsed [bytes]

    # ---- the connection -----------------------------------------------------------------
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        over = len(self.connections) >= self.limits.max_connections
        super().connection_made(transport)
        sock = transport.get_extra_info("socket")
        if sock is not None and sock.family == socket.AF_UNIX:
            self._peer_line = bytearray()
        if over:
            self.connections.discard(self)
            self._refuse(503, f"connections: {self.limits.max_connections} are open, the limit; try again later")
            return
        # Armed at once: a connection that opens and sends nothing is a half-sent request too.
        self._arm(self.limits.header_timeout_s, "headers")

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        if self._refused:
            return
        if self._peer_line is not None:
            rest = self._read_peer_line(data)
            if rest is None:
                return
            data = rest
        if self._awaiting_headers:
            if self._timer is None:  # the first byte of a next request on a kept-alive connection
                self._arm(self.limits.header_timeout_s, "headers")
            self._header_bytes += len(data)
        super().data_received(data)
        if not self._refused and self._awaiting_headers and self._header_bytes > self.limits.max_header_bytes:
            self._refuse(
                431, f"headers: more than {self.limits.max_header_bytes} bytes (request line and headers), the limit"
            )

    def _read_peer_line(self, data: bytes) -> bytes | None:
        """Take the ``ARCSYNC-PEER`` line off the start of the stream: what follows it, or None
        while it is incomplete (or refused: a Unix-socket connection must begin with it)."""
        line = self._peer_line
        assert line is not None
        line += data
        end = line.find(b"\r\n")
        if end < 0:
            if len(line) > PEER_LINE_MAX_BYTES:
                self._peer_line = None
                self._close_unread("peer line: too long")
            return None
        self._peer_line = None
        try:
            prefix, host, port, local_host, local_port = line[:end].decode("ascii").split(" ")
            if prefix != "ARCSYNC-PEER":
                raise ValueError(prefix)
            self.client = (host, int(port))
            self.server = (local_host, int(local_port))
        except ValueError:
            self._close_unread("peer line: not 'ARCSYNC-PEER host port local_host local_port'")
            return None
        return bytes(line[end + 2 :])

    def _close_unread(self, why: str) -> None:
        self._refused = True
        self._disarm()
        log.warning("edge: closed a Unix-socket connection: %s", why)
        if self.transport is not None:
            self.transport.close()

    # ---- parser callbacks (ignored once refused: the rest of a parsed chunk is dropped) ---------
    def on_message_begin(self) -> None:
        if not self._refused:
            self._app_called = False
            self._head_size = len(REQUEST_LINE_OVERHEAD)
            super().on_message_begin()

    def on_url(self, url: bytes) -> None:
        if not self._refused:
            self._count_head(len(url))
        if not self._refused:
            super().on_url(url)

    def on_header(self, name: bytes, value: bytes) -> None:
        if not self._refused:
            self._count_head(len(name) + len(value) + len(HEADER_OVERHEAD))
        if not self._refused:
            super().on_header(name, value)

    def _count_head(self, size: int) -> None:
        """The head's size counted from what the parser hands over, however the bytes arrived:
        one read of a 65 KB head was accepted when only the reads' sizes were counted."""
        self._head_size += size
        if self._head_size > self.limits.max_header_bytes:
            self._refuse(
                431, f"headers: more than {self.limits.max_header_bytes} bytes (request line and headers), the limit"
            )

    def on_headers_complete(self) -> None:
        if self._refused:
            return
        self._awaiting_headers = False
        self._disarm()
        limits = self.limits
        if len(self.headers) > limits.max_header_count:
            self._refuse(
                431, f"headers: {len(self.headers)} header fields, above the limit of {limits.max_header_count}"
            )
            return
        for name, value in self.headers:
            if name == b"content-length":
                # httptools has already refused a malformed or repeated Content-Length (400).
                declared = int(value)
                if declared > limits.max_body_bytes:
                    self._refuse(413, f"body: {declared} bytes is above the limit of {limits.max_body_bytes} bytes")
                    return
        self._body_bytes = 0
        if not self.parser.should_upgrade():
            # (A WebSocket upgrade leaves this protocol: no timer may outlive it and close the socket.)
            self._arm(limits.body_timeout_s, "body")
        super().on_headers_complete()
        self._app_called = True

    def on_body(self, body: bytes) -> None:
        if self._refused:
            return
        self._body_bytes += len(body)
        if self._body_bytes > self.limits.max_body_bytes:
            self._refuse(413, f"body: more than {self.limits.max_body_bytes} bytes (streamed), the limit")
            return
        super().on_body(body)

    def on_message_complete(self) -> None:
        if self._refused:
            return
        self._disarm()
        self._awaiting_headers = True
        self._header_bytes = 0
        super().on_message_complete()

    # ---- refusing ----------------------------------------------------------------------
    def _arm(self, delay_s: float, what: str) -> None:
        self._disarm()
        self._timer = self.loop.call_later(delay_s, self._timed_out, what, delay_s)

    def _disarm(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _timed_out(self, what: str, delay_s: float) -> None:
        self._timer = None
        if not self._refused:
            self._refuse(408, f"{what}: not complete within {delay_s:g} s, the limit")

    def _refuse(self, status: int, detail: str) -> None:
        """Answer ``status`` (unless the app has started its own answer), close, read nothing more."""
        self._refused = True
        self._disarm()
        log.warning("edge: %s %s (%s)", status, detail, self.client)
        cycle = self.cycle if self._app_called else None
        # An app that has begun its answer (a 401 before the body, say) keeps it; only the close is ours.
        started = cycle is not None and cycle.response_started
        if cycle is not None and not cycle.response_complete:
            # The app (if it was called) sees a disconnect on its next receive and its answer is dropped.
            cycle.disconnected = True
            cycle.message_event.set()
        transport = self.transport
        if transport is not None and not transport.is_closing():
            if not started:
                transport.write(refusal(status, detail))
            if self._peer_line is not None and transport.can_write_eof():
                # Behind the state server (a Unix socket): end our side and drop what still comes
                # for a moment before closing.  Closed at once with the client's bytes unread, the
                # socket resets the state server's writes, and asyncio then drops the connection
                # with our answer still unread in it.
                transport.write_eof()
                asyncio.get_running_loop().call_later(REFUSAL_LINGER_S, transport.close)
            else:
                transport.close()


def protocol_class(limits: EdgeLimits) -> type[BoundedHttpToolsProtocol]:
    """A protocol class for uvicorn's ``http=`` option held to ``limits``."""
    return type("EdgeProtocol", (BoundedHttpToolsProtocol,), {"limits": limits})
