"""viser's own listener opens only for the relay: a secret made at each start, checked at the handshake.

viser 1.1.1 checks neither Origin nor Host, and binding it to 127.0.0.1 still lets any local
user, or any page in the operator's browser that finds the port, open its WebSocket and press
its buttons (measured: Enable worked that way).  So every request to viser's port — the
WebSocket upgrade and the plain HTTP page alike — must carry :data:`DOOR_HEADER` with the
secret that only this process knows (``secrets.token_urlsafe(32)``, new at every start) and
that the relay in :mod:`server.console.proxy` sends upstream.  Anything else gets HTTP 403
from the handshake itself: no WebSocket opens, so viser never creates a client id, never runs
its connect callbacks and never reads a message from it.  A browser cannot be made to send the
header (a page's ``WebSocket`` sets no custom headers), and the secret never leaves the server.

Why a patch, and what it relies on (viser==1.1.1, pinned exactly in pyproject.toml):

- viser takes no option for this and cannot listen on a Unix socket: ``WebsockServer`` calls
  ``websockets.asyncio.server.serve(ws_handler, host, port, process_request=…)`` with fixed
  arguments, from a closure in its own thread, and reads its port from the bound socket.
- websockets' documented hook for refusing a handshake is that ``process_request``, which viser
  uses to serve its page (and which returns ``None`` for upgrades).  So, while
  :class:`viser.ViserServer` is being constructed (its ``__init__`` starts the server thread and
  returns only once the port is bound), ``websockets.asyncio.server.serve`` is replaced by a
  function that wraps viser's ``process_request`` in the door and then calls the real ``serve``;
  the original is put back at once.  viser looks ``serve`` up on the module at call time, so it
  sees the wrapper; a ``serve`` call from any other module in that window passes unchanged.
- If viser stops calling ``serve`` that way, the door would not be installed: :func:`start_viser`
  then refuses to start, and it also knocks at the door (without and with the secret) before it
  returns, so a console never runs with the door open.  ``tests/e2e/test_viser_door.py`` checks the
  same facts and fails loudly if viser's internals change.
"""

from __future__ import annotations

import contextlib
import hmac
import http
import http.client
import secrets
import threading
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass
from typing import Any

import viser
import websockets.asyncio.server as ws_server
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

from server.console import wakeups

VISER_VERSION = "1.1.1"
"""The viser release whose internals this module relies on (see the module docstring)."""
DOOR_HEADER = "x-arcsync-door"
"""Request header carrying the secret from the relay to viser's own listener."""
ROLE_HEADER = "x-arcsync-role"
"""Request header by which the relay tells viser who a browser is: :data:`OPERATOR` (it showed the
token cookie) or :data:`WATCHER`.  Trusted only because it arrives with the door's secret."""
TAB_HEADER = "x-arcsync-tab"
"""Request header by which the relay tells viser the browser tab a socket comes from (the page's
``?arcsyncTab=``, see ``web_assets/viser-page.js``): a reconnected socket of the same tab gets
back what its operator had typed (:mod:`server.console.drafts`)."""
OPERATOR = "operator"
WATCHER = "watcher"
SECRET_BYTES = 32
"""Random bytes in each start's secret (``secrets.token_urlsafe``: 43 characters)."""
PROBE_TIMEOUT_S = 5.0
"""How long the start-up knock at viser's port may take [s]."""
PROBE_PATH = "/arcsync-door-probe"
"""A path viser does not serve: past the door it answers 404, in front of it the door answers 403."""

ProcessRequest = Callable[[ServerConnection, Request], Awaitable[Response | None] | Response | None]
"""websockets' handshake hook: a response refuses the handshake, ``None`` lets it proceed."""

_swap_lock = threading.Lock()
"""Serialises the temporary replacement of ``websockets.asyncio.server.serve``."""


class DoorError(RuntimeError):
    """viser could not be started with the door in front of it (its internals changed?)."""


@dataclass(frozen=True)
class ViserUpstream:
    """Where the relay finds viser, and the secret it must show there."""

    port: int
    secret: str

    def headers(self, role: str = WATCHER, tab: str | None = None) -> dict[str, str]:
        """The headers of every relay request to viser's port, for a browser of ``role`` (in ``tab``)."""
        headers = {DOOR_HEADER: self.secret, ROLE_HEADER: role}
        if tab is not None:
            headers[TAB_HEADER] = tab
        return headers


def client_role(server: viser.ViserServer, client_id: int) -> str:
    """:data:`OPERATOR` or :data:`WATCHER`: what the relay said of client ``client_id`` at its handshake.

    viser keeps each client's websockets connection (with the handshake's request) in its
    server's ``_live_connections`` (viser 1.1.1, set before the connect callbacks run).  Anything
    unexpected there (viser changed, the client already gone, no header) reads as a watcher: a
    console that cannot tell who it is talking to draws no controls.
    """
    return OPERATOR if _handshake_header(server, client_id, ROLE_HEADER) == OPERATOR else WATCHER


def client_tab(server: viser.ViserServer, client_id: int) -> str | None:
    """The browser tab the relay said client ``client_id`` comes from; None if it said none."""
    return _handshake_header(server, client_id, TAB_HEADER)


def _handshake_header(server: viser.ViserServer, client_id: int, name: str) -> str | None:
    """Header ``name`` of client ``client_id``'s handshake (the relay's, through the door)."""
    live = getattr(getattr(server, "_websock_server", None), "_live_connections", None)
    connection = live.get(client_id) if isinstance(live, dict) else None
    request = getattr(connection, "request", None)
    value = request.headers.get(name) if request is not None else None
    return value if isinstance(value, str) else None


def secret_matches(expected: str, given: str | None) -> bool:
    """Whether ``given`` is the secret (constant-time; a missing header never matches)."""
    if given is None:
        return False
    return hmac.compare_digest(given.encode("utf-8", "surrogateescape"), expected.encode("utf-8"))


def guard(inner: ProcessRequest | None, secret: str) -> ProcessRequest:
    """A ``process_request`` that answers 403 without the secret and otherwise defers to ``inner``.

    ``inner`` is viser's own (its page server, ``None`` for an upgrade) or ``None``, when the
    request then proceeds to the WebSocket handshake.
    """

    def door(connection: ServerConnection, request: Request) -> Awaitable[Response | None] | Response | None:
        if not secret_matches(secret, request.headers.get(DOOR_HEADER)):
            return connection.respond(http.HTTPStatus.FORBIDDEN, "viser: reach the console through /viser/\n")
        return None if inner is None else inner(connection, request)

    return door


def _is_visers(handler: Any) -> bool:
    """Whether a ``serve`` call comes from viser's WebsockServer (its handler is defined there)."""
    return getattr(handler, "__module__", None) == "viser.infra._infra"


@contextlib.contextmanager
def _doors_on_viser_serve(secret: str) -> Iterator[list[int]]:
    """While open, viser's ``serve`` calls get the door; yields a list that gains one entry per call."""
    original = ws_server.serve
    guarded: list[int] = []

    def serve_with_door(handler: Any, *args: Any, **kwargs: Any) -> ws_server.serve:
        if _is_visers(handler):
            kwargs["process_request"] = guard(kwargs.get("process_request"), secret)
            guarded.append(1)
        return original(handler, *args, **kwargs)

    with _swap_lock:
        ws_server.serve = serve_with_door  # type: ignore[misc,assignment]
        try:
            yield guarded
        finally:
            ws_server.serve = original  # type: ignore[misc]


def knock(port: int, secret: str | None) -> int:
    """The HTTP status viser's port answers a GET of :data:`PROBE_PATH` with (``secret`` or none)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=PROBE_TIMEOUT_S)
    try:
        conn.request("GET", PROBE_PATH, headers={} if secret is None else {DOOR_HEADER: secret})
        status = conn.getresponse().status
    finally:
        conn.close()
    return status


def start_viser(host: str, port: int, **kwargs: Any) -> tuple[viser.ViserServer, ViserUpstream]:
    """A running :class:`viser.ViserServer` whose listener opens only with the secret; and how to reach it.

    Raises :class:`DoorError` (with viser stopped) if the installed viser is not the one this
    relies on, if its server was started without passing through the door, or if the start-up
    knock shows the door open (403 without the secret, 404 with it, is what a closed door answers).
    """
    if viser.__version__ != VISER_VERSION:
        raise DoorError(f"viser {viser.__version__} installed; server.console.door relies on {VISER_VERSION}")
    secret = secrets.token_urlsafe(SECRET_BYTES)
    wakeups.install()
    with _doors_on_viser_serve(secret) as guarded:
        server = viser.ViserServer(host=host, port=port, **kwargs)
    upstream = ViserUpstream(server.get_port(), secret)
    try:
        if not guarded:
            raise DoorError("viser started its server without websockets.asyncio.server.serve: no door")
        if not wakeups.installed_on(server):
            raise DoorError("viser's broadcast buffer is not server.console.wakeups' (viser's internals changed?)")
        try:
            answers = (knock(upstream.port, None), knock(upstream.port, secret))
        except OSError as exc:
            raise DoorError(f"viser's port {upstream.port} did not answer the start-up knock: {exc!r}") from exc
        if answers != (http.HTTPStatus.FORBIDDEN, http.HTTPStatus.NOT_FOUND):
            raise DoorError(f"viser's port answered {answers} without / with the secret, not (403, 404)")
    except DoorError:
        with contextlib.suppress(Exception):
            server.stop()
        raise
    return server, upstream
