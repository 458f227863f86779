"""The e-stop's own listener: a small process that answers ``POST /api/estop`` and nothing else.

Why a process of its own: the API's event loop, thread pool and GIL are what a flood of
clients exhausts, and an e-stop that queues behind them is late by however long the queue is.
This process shares nothing with the API but the token: it raises the loop's shared-memory
e-stop request (:mod:`server.estop.channel`), which the loop checks at the start of every period,
and waits for the loop's acknowledgement (the tick it latched at) to answer.  It keeps working
while the API is flooded, hung or stopped (SIGSTOP), and exits when the API process is gone.

HTTP is kept to what an e-stop needs, and bounded like the API's edge: one request per
connection (``connection: close``), request line and headers at most ``max_header_bytes``,
complete within ``header_timeout_s`` (408), at most ``max_connections`` open (the oldest is
dropped for a new one, so clients that hold connections open cannot lock a real one out for
longer than it takes to connect again).

An e-stop acts on its request line: once ``POST /api/estop HTTP/1.x`` has arrived, the loop is
asked to latch, before a header is read.  Whatever else is wrong with the request (a body, a
content type, a malformed or oversized header, headers that never end) is answered after the
latch, in the answer's ``ignored``: a script's ``httpx.post(url, json={})`` stops the machine as
a bare POST does.  Only the method and the path decide (``GET /api/estop`` is still 405: a safe
method must stay safe, or a browser's prefetch would stop a machine).  ``GET /healthz`` answers
whether the loop is acknowledging.  Authorisation is :func:`server.auth.estop_admitted`, the same
as the API's: it admits anyone, and only a site that tightens it makes the listener wait for the
headers (and the token) before it latches.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import selectors
import socket
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection

from server.auth import estop_admitted
from server.estop.channel import EstopChannel

log = logging.getLogger("arcsync.estop")

_REASONS = {
    200: "OK",
    400: "Bad Request",
    401: "Unauthorized",
    404: "Not Found",
    405: "Method Not Allowed",
    408: "Request Timeout",
    413: "Content Too Large",
    431: "Request Header Fields Too Large",
    503: "Service Unavailable",
}
PARENT_CHECK_S = 0.1
"""How often the listener checks that the API process still exists [s]."""


@dataclass(frozen=True)
class EstopPortSettings:
    """What the listener process needs (``server.estop`` in the config, the token, the channel)."""

    channel_name: str
    token: str
    host: str
    port: int
    max_connections: int
    max_header_bytes: int
    header_timeout_s: float
    ack_timeout_s: float
    parent_pid: int
    realtime_priority: int = 0


def response(status: int, body: dict[str, object]) -> bytes:
    """A whole HTTP/1.1 answer that closes the connection."""
    data = json.dumps(body).encode()
    head = (
        f"HTTP/1.1 {status} {_REASONS[status]}\r\ncontent-type: application/json\r\n"
        f"content-length: {len(data)}\r\nconnection: close\r\n"
    )
    if status == 401:
        head += "www-authenticate: Bearer\r\n"
    return (head + "\r\n").encode("latin-1") + data


@dataclass
class _Client:
    sock: socket.socket
    opened_s: float
    data: bytearray
    latched: tuple[int, dict[str, object]] | None = None
    """The e-stop's answer, once its request line asked for it and the loop was asked to latch."""


ESTOP_METHOD, ESTOP_PATH = "POST", "/api/estop"


def asks_estop(data: bytes | bytearray) -> bool:
    """Whether ``data`` begins with a complete request line ``POST /api/estop[?...] HTTP/1.x``."""
    end = data.find(b"\r\n")
    if end < 0:
        return False
    parts = data[:end].decode("latin-1").split(" ")
    return (
        len(parts) == 3
        and parts[0] == ESTOP_METHOD
        and parts[1].split("?", 1)[0] == ESTOP_PATH
        and parts[2].startswith("HTTP/1.")
    )


class EstopListener:
    """The listener's state: its socket, its clients, the channel to the loop."""

    def __init__(self, settings: EstopPortSettings, sock: socket.socket) -> None:
        self.settings = settings
        self.sock = sock
        self.channel = EstopChannel(settings.channel_name)
        self.selector = selectors.DefaultSelector()
        self.selector.register(sock, selectors.EVENT_READ)
        self.clients: dict[int, _Client] = {}
        self.open_to_anyone = estop_admitted(settings.token, None)
        """Whether anyone may e-stop (the default policy): then the request line alone latches."""

    def serve(self) -> None:
        """Run until the API process is gone."""
        next_parent_check = time.monotonic() + PARENT_CHECK_S
        while True:
            for key, _ in self.selector.select(timeout=min(PARENT_CHECK_S, self.settings.header_timeout_s / 4)):
                if key.fileobj is self.sock:
                    self._accept()
                else:
                    self._read(key.fd)
            now = time.monotonic()
            for fd, client in list(self.clients.items()):
                if now - client.opened_s > self.settings.header_timeout_s:
                    limit_s = self.settings.header_timeout_s
                    self._refuse(fd, 408, f"headers: not complete within {limit_s:g} s, the limit")
            if now >= next_parent_check:
                next_parent_check = now + PARENT_CHECK_S
                if os.getppid() != self.settings.parent_pid:
                    log.error("estop: the API process (pid %d) is gone; exiting", self.settings.parent_pid)
                    return

    def _accept(self) -> None:
        try:
            sock, _ = self.sock.accept()
        except (BlockingIOError, InterruptedError, ConnectionAbortedError):
            return
        if len(self.clients) >= self.settings.max_connections:
            # Drop the oldest rather than refuse the newest: a real e-stop arriving while the port is
            # held open by idle connections gets in, and each of those held it 1 s at most anyway.
            oldest = min(self.clients, key=lambda fd: self.clients[fd].opened_s)
            self._close(oldest)
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.clients[sock.fileno()] = _Client(sock, time.monotonic(), bytearray())
        self.selector.register(sock, selectors.EVENT_READ)

    def _read(self, fd: int) -> None:
        client = self.clients.get(fd)
        if client is None:
            return
        try:
            chunk = client.sock.recv(self.settings.max_header_bytes + 1)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._close(fd)
            return
        if not chunk:
            self._close(fd)
            return
        client.data += chunk
        if client.latched is None and self.open_to_anyone and asks_estop(client.data):
            client.latched = self._latch()  # first: nothing that follows can keep it from acting
        end = client.data.find(b"\r\n\r\n")
        too_large = f"headers: more than {self.settings.max_header_bytes} bytes, the limit"
        if end < 0:
            if len(client.data) > self.settings.max_header_bytes:
                self._refuse(fd, 431, too_large)
            return
        if end + 4 > self.settings.max_header_bytes:
            self._refuse(fd, 431, too_large)
            return
        status, body = self._handle(bytes(client.data[:end]), client.latched)
        self._answer(fd, status, body)

    def _refuse(self, fd: int, status: int, detail: str) -> None:
        """Answer ``status`` with ``detail``, or, if the request had already latched the e-stop,
        the e-stop's answer with ``detail`` among what it ignored."""
        client = self.clients.get(fd)
        if client is not None and client.latched is not None:
            latched_status, body = client.latched
            self._answer(fd, latched_status, {**body, "ignored": [detail]})
        else:
            self._answer(fd, status, {"detail": detail})

    def _handle(
        self, head: bytes, latched: tuple[int, dict[str, object]] | None = None
    ) -> tuple[int, dict[str, object]]:
        """The answer to one request's head (request line and headers, without the blank line);
        ``latched``: the e-stop's answer if the request line already latched it."""
        if latched is not None:
            return latched[0], {**latched[1], **self._ignored(head)}
        lines = head.decode("latin-1").split("\r\n")
        parts = lines[0].split(" ")
        if len(parts) != 3 or not parts[2].startswith("HTTP/1."):
            return 400, {"detail": "request line: not 'METHOD /path HTTP/1.x'"}
        method, path, _ = parts
        headers: dict[str, str] = {}
        for line in lines[1:]:
            name, sep, value = line.partition(":")
            if not sep or not name or name != name.strip():
                return 400, {"detail": f"headers: {line[:60]!r} is not 'name: value'"}
            headers[name.lower()] = value.strip()
        if path == "/healthz" and method == "GET":
            return 200, {"ok": True, "pending": self.channel.pending()}
        if path.split("?", 1)[0] != ESTOP_PATH:
            return 404, {"detail": f"path: {path[:100]!r}: this port answers POST /api/estop only"}
        if method != ESTOP_METHOD:
            return 405, {"detail": f"method: {method[:20]!r}: /api/estop takes POST"}
        # Only where a site has tightened estop_admitted does an e-stop get here unlatched.
        if not estop_admitted(self.settings.token, headers.get("authorization")):
            return 401, {"detail": "authorization: a valid 'Bearer <token>' header is required to e-stop"}
        status, body = self._latch()
        return status, {**body, **self._ignored(head)}

    def _ignored(self, head: bytes) -> dict[str, object]:
        """What an e-stop request carried that it did not need, as ``{"ignored": [...]}`` (or nothing)."""
        notes: list[str] = []
        for line in head.decode("latin-1").split("\r\n")[1:]:
            name, sep, value = line.partition(":")
            if not sep or not name or name != name.strip():
                notes.append(f"headers: {line[:60]!r} is not 'name: value'")
                continue
            name, value = name.lower(), value.strip()
            if name == "transfer-encoding" or (name == "content-length" and value != "0"):
                notes.append(f"body: {name} {value[:40]!r}: the e-stop takes no body; it was not looked at")
        return {"ignored": notes} if notes else {}

    def _latch(self) -> tuple[int, dict[str, object]]:
        """Ask the loop to latch the e-stop and wait for its acknowledgement: the answer to give."""
        t0 = time.perf_counter()
        requested_tick = self.channel.tick()
        number = self.channel.request()
        tick = self.channel.wait_latched(number, self.settings.ack_timeout_s)
        waited_ms = round((time.perf_counter() - t0) * 1e3, 3)
        if tick is None:
            return 503, {
                "detail": f"loop: did not latch the e-stop within {self.settings.ack_timeout_s:g} s; "
                "the request stays raised and the loop latches it when it runs",
                "waited_ms": waited_ms,
            }
        # requested_tick: the loop's last finished period when the request was raised; the e-stop is
        # in force from ``tick`` on (the loop checks before each period), so 1 is as soon as it gets.
        return 200, {
            "state": "estop",
            "tick": tick,
            "requested_tick": requested_tick,
            "latched_in_ms": waited_ms,
            "source": "estop_port",
        }

    def _answer(self, fd: int, status: int, body: dict[str, object]) -> None:
        client = self.clients.get(fd)
        if client is not None:
            # A few hundred bytes on a fresh connection: the socket buffer always takes them.
            with contextlib.suppress(OSError):
                client.sock.send(response(status, body))
        self._close(fd)

    def _close(self, fd: int) -> None:
        client = self.clients.pop(fd, None)
        if client is None:
            return
        self.selector.unregister(client.sock)
        client.sock.close()


def listener_main(settings: EstopPortSettings, ready: Connection) -> None:
    """The listener process: bind, say which port (or why not) on ``ready``, then serve."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if settings.realtime_priority > 0:
        # Below the loop, above every normal process: on a busy host the fair scheduler let this
        # process wait 14-83 ms (p99 of 100 e-stops) behind the API and other load.  Its work per
        # request is bounded (headers <= max_header_bytes, no body), and the kernel's RT throttling
        # (sched_rt_runtime_us) keeps a flood of connections to it from taking a core outright.
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.realtime_priority))
        except OSError as exc:
            log.warning(
                "estop: real-time priority %d not granted (%s); normal scheduling", settings.realtime_priority, exc
            )
    try:
        sock = socket.create_server((settings.host, settings.port), backlog=64, reuse_port=False)
    except OSError as exc:
        ready.send(("error", f"server.estop: cannot listen on {settings.host}:{settings.port}: {exc.strerror}"))
        return
    sock.setblocking(False)
    ready.send(("ready", sock.getsockname()[1]))
    ready.close()
    listener = EstopListener(settings, sock)
    listener.serve()


class EstopPort:
    """The API process's handle on the listener process: started at once, bound or refused."""

    START_TIMEOUT_S = 30.0

    def __init__(self, settings: EstopPortSettings) -> None:
        import multiprocessing as mp

        from arcsync_core.errors import ConfigError

        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=listener_main, args=(settings, child), name="arcsync-estop", daemon=True)
        self.process.start()
        child.close()
        if not parent.poll(self.START_TIMEOUT_S):
            self.stop()
            raise ConfigError(f"server.estop: the e-stop listener did not start within {self.START_TIMEOUT_S:g} s")
        tag, info = parent.recv()
        parent.close()
        if tag != "ready":
            self.stop()
            raise ConfigError(str(info))
        self.host = settings.host
        self.port = int(info)
        log.info("estop: listening on %s:%d (POST /api/estop)", self.host, self.port)

    def stop(self) -> None:
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(2.0)
