"""One origin for the console: viser, listening on 127.0.0.1 only, reached through the API's port.

``GET /viser/`` returns viser's client page and the WebSocket at ``/viser`` is relayed both ways
to viser's own server.  viser checks neither Origin nor Host, so anyone who reaches its port
drives its GUI: its listener refuses every request without the secret of this start
(:mod:`server.console.door`), which only this relay sends, so the two routes here are the only
way in.  A browser with the session cookie comes in as an operator; one without it as a watcher
(every read is open over REST too): the relay tells viser which (the console then draws no
control for a watcher), and itself lets through from a watcher only the messages that change
nothing but its own view (:data:`WATCHER_MESSAGES`), closing its socket on any other.

The WebSocket also refuses a browser whose ``Origin`` is not this server's own (see
:func:`origin_is_own`).  The viser client opens its WebSocket at its page's URL without the
trailing slash, and refuses a server that does not select its ``viser-v<version>``
subprotocol, so the relay offers the browser's subprotocol upstream and accepts the browser
with the same one.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
from typing import Any
from urllib.parse import urlsplit

import httpx
import msgspec
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.websockets import WebSocketDisconnect, WebSocketState
from websockets.asyncio.client import connect as ws_connect
from websockets.exceptions import ConnectionClosed, WebSocketException

from server.console.browsers import BROWSER_COOKIE, LOCKED_CLOSE
from server.console.door import OPERATOR, WATCHER, ViserUpstream
from server.console.session import cookie_matches
from server.console.state import operator_sockets, viser_upstream, write_token

log = logging.getLogger("arcsync.console")
FOREIGN_ORIGIN_CLOSE = 4403
"""WebSocket close code for a browser whose page is not this server's (closed before accept: HTTP 403)."""
UPSTREAM_UNAVAILABLE_CLOSE = 1013
"""WebSocket close code when viser does not answer ("try again later")."""
MAX_MESSAGE_BYTES = 50 * 1024 * 1024
"""Largest relayed message: viser's own limit."""
WATCHER_WRITE_CLOSE = 4405
"""WebSocket close code for a watcher that sent anything but a view message (a GUI update, a click)."""
WATCHER_MESSAGES = frozenset({"ViewerCameraMessage", "GetRenderResponseMessage", "LocalStorageGetItemResponseMessage"})
"""What a watcher's browser may send viser: its own camera (viser counts a client as connected
only after its first one) and answers to viser's own requests.  Everything else a viser client
can send (GUI updates and button holds, form submits, scene clicks, drags and pointer events,
file uploads, commands, share requests) is a write, and refused."""


NO_FOREIGN_FRAMES = {"content-security-policy": "frame-ancestors 'self'", "x-frame-options": "SAMEORIGIN"}
"""Headers of the console page: only this server's own pages may frame it.  Another port of the
same host is the same *site*, so the SameSite=Strict cookie would reach a frame of /viser/ on a
page served there, and that frame's WebSocket carries this server's Origin: without these, such
a page could lay the console under its own buttons (clickjacking)."""
PAGE_SCRIPT = b'<script src="/assets/viser-page.js"></script>'
"""Put first in the head of viser's page: the console's own adjustments that must run before
viser's bundle (``web_assets/viser-page.js``: no antialiasing on software WebGL)."""
TAB_PARAM = "arcsyncTab"
"""Query parameter of the console's socket naming its browser tab (``web_assets/viser-page.js``)."""
TAB_ID = re.compile(r"[0-9a-f]{32}")
"""What a tab id looks like (16 random bytes in hex); anything else is ignored, not relayed."""
DEFAULT_PORTS = {"http": 80, "https": 443}
"""The port an origin or Host without one means, by scheme."""


def _origin_key(scheme: str, netloc: str) -> tuple[str, str, int] | None:
    """``(scheme, host, port)`` of ``scheme://netloc`` with the default port filled in; ``None`` if malformed."""
    if scheme not in DEFAULT_PORTS or not netloc or any(c in netloc for c in "/?#@"):
        return None
    parts = urlsplit(f"{scheme}://{netloc}")
    try:
        port = parts.port
    except ValueError:
        return None
    if not parts.hostname:
        return None
    return scheme, parts.hostname.lower(), DEFAULT_PORTS[scheme] if port is None else port


def origin_is_own(ws: WebSocket) -> bool:
    """Whether the WebSocket's ``Origin`` is this server's own origin: the scheme of the request
    (``ws`` → ``http``, ``wss`` → ``https``) with the host and port of its ``Host`` header.

    Browsers always send ``Origin`` on a WebSocket, so one without it (or with ``null``, from a
    sandboxed frame or a file) is refused too; a non-browser client sends the right one itself.
    The cookie is ``SameSite=Strict`` already, but this holds even where a browser would send it
    from a sibling site on the same host (another port of 127.0.0.1 is the same *site*).
    """
    origin = ws.headers.get("origin")
    host = ws.headers.get("host")
    if origin is None or host is None:
        return False
    scheme, sep, netloc = origin.partition("://")
    if not sep:
        return False
    own_scheme = "https" if ws.url.scheme == "wss" else "http"
    given = _origin_key(scheme.lower(), netloc)
    return given is not None and given == _origin_key(own_scheme, host)


router = APIRouter()
"""``/viser/`` (the page) and ``/viser`` (its WebSocket), behind the token cookie."""


@router.get("/viser", include_in_schema=False)
def viser_bare() -> RedirectResponse:
    return RedirectResponse("/viser/", status_code=307)


@router.get("/viser/", include_in_schema=False)
async def viser_page(request: Request) -> Response:
    # The page itself is the same for operators and watchers: who may act is decided per
    # WebSocket, by the cookie it brings.
    viser: ViserUpstream | None = viser_upstream(request)
    if viser is None:
        return Response("console: not running (server.console.enabled is false)", 503)
    try:
        async with httpx.AsyncClient(timeout=10.0) as client:
            # Identity encoding: the page goes over loopback, and relaying it undecoded
            # would need httpx's raw stream for no gain.  The page is one file (the bundle
            # inlines its scripts and styles), so nothing else is fetched from viser's port.
            upstream = await client.get(
                f"http://127.0.0.1:{viser.port}/", headers={"accept-encoding": "identity", **viser.headers()}
            )
    except httpx.HTTPError as exc:
        return Response(f"console: viser did not answer: {exc!r}", 502)
    content_type = upstream.headers.get("content-type", "text/html; charset=utf-8")
    return Response(
        with_page_script(upstream.content),
        upstream.status_code,
        headers={"content-type": content_type, "cache-control": "no-store", **NO_FOREIGN_FRAMES},
    )


def with_page_script(page: bytes) -> bytes:
    """viser's page with :data:`PAGE_SCRIPT` first in its ``<head>`` (unchanged if it has none)."""
    head = page.find(b"<head>")
    if head < 0:
        return page
    at = head + len(b"<head>")
    return page[:at] + PAGE_SCRIPT + page[at:]


@router.websocket("/viser")
async def viser_socket(ws: WebSocket) -> None:
    if not origin_is_own(ws):
        await ws.close(code=FOREIGN_ORIGIN_CLOSE, reason="console: open it from this server's own page")
        return
    role = OPERATOR if cookie_matches(write_token(ws), ws) else WATCHER
    viser: ViserUpstream | None = viser_upstream(ws)
    offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    viser_protocols = [p for p in offered if p.startswith("viser-v")]
    if viser is None or not viser_protocols:
        await ws.close(code=1002, reason="console: a viser client must offer its viser-v<version> subprotocol")
        return
    tab = ws.query_params.get(TAB_PARAM)
    try:
        upstream = await ws_connect(
            f"ws://127.0.0.1:{viser.port}",
            subprotocols=viser_protocols,  # type: ignore[arg-type]
            additional_headers=viser.headers(role, tab if tab is not None and TAB_ID.fullmatch(tab) else None),
            max_size=MAX_MESSAGE_BYTES,
            compression=None,
            open_timeout=10.0,
        )
    except (OSError, WebSocketException, TimeoutError):
        await ws.close(code=UPSTREAM_UNAVAILABLE_CLOSE, reason="console: viser did not answer")
        return
    await ws.accept(subprotocol=upstream.subprotocol)
    # An operator's socket ends when its browser locks (another tab's Lock): see server.console.browsers.
    browser_id = ws.cookies.get(BROWSER_COOKIE) if role == OPERATOR else None
    locked = operator_sockets(ws).register(browser_id) if browser_id else None
    try:
        await _relay(ws, upstream, watcher=role == WATCHER, locked=locked)
    finally:
        if browser_id and locked is not None:
            operator_sockets(ws).unregister(browser_id, locked)
        await upstream.close()
        # A browser that went away first: closing our side then raises WebSocketDisconnect
        # (Starlette's word for "the peer is gone"), which was logged as an unhandled traceback.
        if (
            ws.application_state is not WebSocketState.DISCONNECTED
            and ws.client_state is not WebSocketState.DISCONNECTED
        ):
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await ws.close()


def watcher_may_send(data: bytes | str | None) -> bool:
    """Whether a watcher's browser→viser message is one of :data:`WATCHER_MESSAGES` (viser's client
    sends one msgpack map per message, its ``type`` naming the message class)."""
    if not isinstance(data, bytes):
        return False
    try:
        decoded = msgspec.msgpack.decode(data)
    except msgspec.DecodeError:
        return False
    return isinstance(decoded, dict) and decoded.get("type") in WATCHER_MESSAGES


async def _relay(ws: WebSocket, upstream: Any, *, watcher: bool, locked: asyncio.Event | None = None) -> None:
    """Copy messages both ways until either side closes; a watcher's writes close its socket, and
    ``locked`` being set closes it (:data:`LOCKED_CLOSE`)."""

    async def browser_to_viser() -> None:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            payload = data if data is not None else message.get("text", "")
            if watcher and not watcher_may_send(payload):
                # Never forwarded: viser would not act on it either (a watcher has no controls, and
                # a client's GUI updates reach only its own), but the relay does not rely on that.
                log.warning("console: a watcher sent a write; its connection is closed")
                await ws.close(code=WATCHER_WRITE_CLOSE, reason="console: a watcher cannot act; give the token")
                return
            await upstream.send(payload)

    async def viser_to_browser() -> None:
        async for data in upstream:
            if isinstance(data, bytes):
                await ws.send_bytes(data)
            else:
                await ws.send_text(data)

    async def until_locked(event: asyncio.Event) -> None:
        await event.wait()
        await ws.close(code=LOCKED_CLOSE, reason="console: locked in this browser; give the token")

    tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
    if locked is not None:
        tasks.append(asyncio.create_task(until_locked(locked)))
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, ConnectionClosed, WebSocketDisconnect, RuntimeError):
                await task
