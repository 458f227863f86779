"""One door to the console: viser's own port refuses everyone but the relay, and the relay refuses
foreign pages.  The real server (uvicorn, its loop process) and real Chromium; no mocks.

viser's port is not published anywhere (nobody but the relay needs it): the tests find it the
way an intruder on this host would, as the API process's other listening TCP port (``/proc``).
Every refusal is checked against the machine's state over REST, and the attack used on viser's
port is shown to work where it is allowed (through the relay with the cookie and the right
Origin), so a door left open would fail these tests rather than pass them vacuously.
"""

from __future__ import annotations

import contextlib
import http
import os
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import msgspec.msgpack
import pytest
import viser
import websockets.asyncio.server as ws_server
from playwright.sync_api import TimeoutError as PlaywrightTimeout
from starlette.websockets import WebSocket
from viser._messages import GuiUpdateMessage
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection
from websockets.sync.client import connect as ws_connect

from server.console.door import DOOR_HEADER, VISER_VERSION, DoorError, knock, start_viser
from server.console.proxy import WATCHER_WRITE_CLOSE, origin_is_own
from server.console.session import COOKIE
from tests.browser import launch_or_fail
from tests.service_harness import TOKEN, Server, write_config
from tests.viser_wire import SUBPROTOCOL, camera_message, gui_messages

OPEN_TIMEOUT_S = 10.0
"""How long a WebSocket handshake may take [s] (this VM is shared and often busy)."""
FIND_BUTTON_TIMEOUT_S = 20.0
"""How long the attack may read viser's replayed GUI looking for the button [s]."""
RENDER_WAIT_MS = 6_000
"""How long Chromium at viser's own port is given to show an Enable button [ms] (without the
door, viser's client shows it within ~1-3 s here)."""
STATE_SETTLE_S = 1.0
"""After a refused attempt, how long to wait before checking that nothing changed [s]: a GUI
callback runs on viser's thread pool and the command reaches the loop within a few cycles."""


# ---- finding viser's port the way an intruder would -------------------------------------


def _listening_tcp_ports(pid: int) -> set[int]:
    """TCP ports a process listens on: its socket inodes (``/proc/<pid>/fd``) in LISTEN state in
    ``/proc/<pid>/net/tcp{,6}``."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        target = os.readlink(fd)
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    ports = set()
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: TCP_LISTEN
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(write_config(tmp_path_factory.mktemp("door")))
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def viser_port(server: Server) -> int:
    # viser starts in the lifespan, before /healthz answers; its port is the other one listening.
    others = _listening_tcp_ports(server.proc.pid) - {server.port}
    assert len(others) == 1, f"expected the API port and viser's, the API process listens on {others | {server.port}}"
    return others.pop()


@pytest.fixture
def machine(server: Server) -> Server:
    """The server with its machine disabled (the attacks below try to enable it)."""
    state = server.state()["state"]
    if state in ("fault", "estop"):
        assert server.post("/api/reset").status_code == 200
    server.post("/api/disable")
    server.wait_for(lambda: server.state()["state"] == "disabled", 5.0, "the machine to be disabled")
    return server


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with launch_or_fail() as b:
        yield b


# ---- the attack: a crafted GUI update ---------------------------------------------------


def _press(ws: ClientConnection, label: str) -> str:
    """Read the replayed GUI until the button ``label`` appears, then send the update a click sends;
    the button's uuid.  This is what any client of viser's socket can do: no browser is needed.

    viser counts a client as connected (and runs its GUI callbacks) only after its first camera
    message, so one is sent first, as the browser's client does.
    """
    ws.send(camera_message())
    deadline = time.monotonic() + FIND_BUTTON_TIMEOUT_S
    while time.monotonic() < deadline:
        frame = ws.recv(timeout=FIND_BUTTON_TIMEOUT_S)
        assert isinstance(frame, bytes)
        for message in gui_messages(frame):
            if message.get("type") == "GuiButtonMessage" and message["props"]["label"] == label:
                update = GuiUpdateMessage(uuid=message["uuid"], updates={"value": True})
                ws.send(msgspec.msgpack.encode(update.as_serializable_dict()))
                return str(message["uuid"])
    raise AssertionError(f"no {label!r} button in {FIND_BUTTON_TIMEOUT_S:g} s of viser's messages")


def _refusal(url: str, **connect_kw: Any) -> int:
    """The HTTP status a WebSocket handshake at ``url`` is refused with; fails the test if it opens,
    after trying to press Enable through it (so an open door shows as the machine enabled too)."""
    try:
        with ws_connect(url, subprotocols=[SUBPROTOCOL], open_timeout=OPEN_TIMEOUT_S, **connect_kw) as ws:
            _press(ws, "Enable")
            time.sleep(STATE_SETTLE_S)
    except InvalidStatus as exc:
        return int(exc.response.status_code)
    raise AssertionError(f"{url} opened a viser WebSocket (and Enable was pressed through it)")


def _cookie() -> dict[str, str]:
    return {"Cookie": f"{COOKIE}={TOKEN}"}


# ---- (a) Chromium at viser's own port -----------------------------------------------------


def test_chromium_at_visers_own_port_gets_no_console_and_no_control_acts(
    machine: Server, viser_port: int, browser: Any
) -> None:
    context = browser.new_context()
    try:
        page = context.new_page()
        response = page.goto(f"http://127.0.0.1:{viser_port}/")
        # Without the door viser's client shows its panel within ~1-3 s here: press Enable if it does.
        enable = page.get_by_role("button", name="Enable")
        with contextlib.suppress(PlaywrightTimeout):
            enable.wait_for(timeout=RENDER_WAIT_MS)
            enable.click()
        time.sleep(STATE_SETTLE_S)
        assert machine.state()["state"] == "disabled"
        assert enable.count() == 0
        # What came is the door's refusal: a plain-text 403, with no script that could build a GUI.
        assert response is not None and response.status == 403
        assert "reach the console through /viser/" in page.content()
        assert page.locator("script").count() == 0
        # A script on a page in the operator's browser can still find the port: its WebSocket is
        # refused too (a page cannot add the door's header to a WebSocket).
        outcome = page.evaluate(
            """({url, protocol}) => new Promise((resolve) => {
                 const ws = new WebSocket(url, [protocol]);
                 ws.onopen = () => { ws.close(); resolve("open"); };
                 ws.onclose = () => resolve("closed before open");
                 setTimeout(() => resolve("timeout"), 10000);
               })""",
            {"url": f"ws://127.0.0.1:{viser_port}/?{DOOR_HEADER}=guess", "protocol": SUBPROTOCOL},
        )
        assert outcome == "closed before open"
        time.sleep(STATE_SETTLE_S)
        assert machine.state()["state"] == "disabled"
    finally:
        context.close()


# ---- (b), (c) a raw client at viser's own port -------------------------------------------


def test_visers_own_socket_refuses_the_handshake_without_the_secret(machine: Server, viser_port: int) -> None:
    url = f"ws://127.0.0.1:{viser_port}"
    assert _refusal(url) == 403
    assert _refusal(url, additional_headers={DOOR_HEADER: "not-the-secret"}) == 403
    assert _refusal(url, additional_headers={DOOR_HEADER: ""}) == 403
    assert _refusal(f"{url}/?{DOOR_HEADER}=not-the-secret") == 403
    # The API's own credentials mean nothing there either: only the relay's secret opens it.
    assert (
        _refusal(
            url,
            additional_headers={**_cookie(), "Authorization": f"Bearer {TOKEN}", DOOR_HEADER: TOKEN},
            origin=f"http://127.0.0.1:{viser_port}",
        )
        == 403
    )
    time.sleep(STATE_SETTLE_S)
    assert machine.state()["state"] == "disabled"


def test_visers_own_page_and_files_are_refused(server: Server, viser_port: int) -> None:
    # The page, a file of the client bundle by name, and a path viser does not have: all 403,
    # so the door does not even tell which files exist.
    for path in ("/", "/index.html", "/no-such-file"):
        response = server.http.get(f"http://127.0.0.1:{viser_port}{path}")
        assert response.status_code == 403, path
    # ... while the relay still serves the page (to the cookie).
    page = server.http.get("/viser/", headers=_cookie())
    assert page.status_code == 200 and "<html" in page.text.lower()


# ---- (d) the relay's Origin check -------------------------------------------------------


def test_the_relay_refuses_a_foreign_origin_even_with_the_cookie(machine: Server) -> None:
    url = machine.url.replace("http://", "ws://") + "/viser"
    other_port = machine.port + 1 if machine.port < 65535 else machine.port - 1
    for origin in (
        f"http://127.0.0.1:{other_port}",
        "http://evil.example",
        "null",
        f"https://127.0.0.1:{machine.port}",
        f"http://localhost:{machine.port}",
    ):
        assert _refusal(url, additional_headers={**_cookie(), "Origin": origin}) == 403, origin
    assert _refusal(url, additional_headers=_cookie()) == 403  # no Origin: no browser leaves it out
    # (The right Origin without the cookie opens as a watcher: see the watcher test below.)
    time.sleep(STATE_SETTLE_S)
    assert machine.state()["state"] == "disabled"


def test_the_relay_with_the_right_origin_and_cookie_drives_the_console(machine: Server) -> None:
    # The same crafted Enable that viser's own port refused above works here: the door is the
    # relay, and the attack code is not what stops the intruder.
    url = machine.url.replace("http://", "ws://") + "/viser"
    with ws_connect(
        url, subprotocols=[SUBPROTOCOL], origin=machine.url, additional_headers=_cookie(), open_timeout=OPEN_TIMEOUT_S
    ) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        _press(ws, "Enable")
        machine.wait_for(lambda: machine.state()["state"] == "enabled", 10.0, "the relayed Enable to act")


def _read_until(ws: ClientConnection, found: Any) -> list[dict[str, Any]]:
    """Send a camera message (viser counts the client as connected after it), then read viser's
    messages until ``found(message)``; every message read."""
    ws.send(camera_message())
    seen: list[dict[str, Any]] = []
    deadline = time.monotonic() + FIND_BUTTON_TIMEOUT_S
    while time.monotonic() < deadline:
        frame = ws.recv(timeout=FIND_BUTTON_TIMEOUT_S)
        assert isinstance(frame, bytes)
        for message in gui_messages(frame):
            seen.append(message)
            if found(message):
                return seen
    raise AssertionError(f"not found in {FIND_BUTTON_TIMEOUT_S:g} s of viser's messages")


def _is_button(label: str) -> Any:
    return lambda m: m.get("type") == "GuiButtonMessage" and m["props"]["label"] == label


def test_a_watchers_socket_shows_no_control_and_its_writes_are_refused(machine: Server) -> None:
    """Without the cookie (right Origin) the relay opens the console as a watcher's: viser sends it
    no control, and the relay closes it on the first write: here the click an operator's Enable
    button sends, with that button's real uuid (taken from an operator's socket, open meanwhile,
    where the same click then enables the machine: the write was refused, not misaddressed)."""
    url = machine.url.replace("http://", "ws://") + "/viser"
    kw: dict[str, Any] = {"subprotocols": [SUBPROTOCOL], "origin": machine.url, "open_timeout": OPEN_TIMEOUT_S}
    with ws_connect(url, additional_headers=_cookie(), **kw) as operator:
        enable = _read_until(operator, _is_button("Enable"))[-1]["uuid"]
        with ws_connect(url, **kw) as watcher:

            def watching(m: dict[str, Any]) -> bool:
                return m.get("type") == "GuiMarkdownMessage" and "Watching" in m["props"]["_markdown"]

            seen = _read_until(watcher, watching)
            assert not [m for m in seen if m.get("type") == "GuiButtonMessage"], "a watcher was sent a button"
            assert not [m for m in seen if m.get("type") in ("GuiTextMessage", "GuiNumberMessage")]
            watcher.send(
                msgspec.msgpack.encode(GuiUpdateMessage(uuid=enable, updates={"value": True}).as_serializable_dict())
            )
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    watcher.recv(timeout=10.0)
            assert closed.value.rcvd is not None and closed.value.rcvd.code == WATCHER_WRITE_CLOSE
        time.sleep(STATE_SETTLE_S)
        assert machine.state()["state"] == "disabled"
        operator.send(
            msgspec.msgpack.encode(GuiUpdateMessage(uuid=enable, updates={"value": True}).as_serializable_dict())
        )
        machine.wait_for(lambda: machine.state()["state"] == "enabled", 10.0, "the operator's Enable to act")


@contextlib.contextmanager
def _foreign_page(html: str) -> Iterator[str]:
    """A real HTTP server on another loopback port serving ``html`` at ``/``; its origin.

    Real, not a Playwright route: Chromium's local-network checks treat a routed response as
    coming from nowhere and block its frames for that reason alone, whatever the console says."""
    body = html.encode()

    class Page(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("content-type", "text/html; charset=utf-8")
            self.send_header("content-length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: Any) -> None:  # keep the test output quiet
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()


def test_a_page_on_another_port_cannot_frame_the_console(machine: Server, browser: Any) -> None:
    # The operator's browser holds the cookie; a page served from another port of the same host
    # (the same *site*, so SameSite=Strict still sends the cookie) frames /viser/ under its own
    # buttons.  The console page forbids foreign frames: nothing renders there to be clicked.
    html = f'<html><body><iframe id="c" src="{machine.url}/viser/" width="1000" height="700"></iframe></body></html>'
    context = browser.new_context()
    try:
        context.add_cookies(
            [{"name": COOKIE, "value": TOKEN, "url": machine.url, "httpOnly": True, "sameSite": "Strict"}]
        )
        with _foreign_page(html) as other:
            page = context.new_page()
            page.goto(f"{other}/")
            enable = page.frame_locator("#c").get_by_role("button", name="Enable")
            with contextlib.suppress(PlaywrightTimeout):
                enable.wait_for(timeout=RENDER_WAIT_MS)
                enable.click()
            time.sleep(STATE_SETTLE_S)
            assert machine.state()["state"] == "disabled"
            assert enable.count() == 0
    finally:
        context.close()
    # The page says so itself (the landing page frames it from this origin, which stays allowed).
    headers = machine.get("/viser/", headers=_cookie()).headers
    assert headers["content-security-policy"] == "frame-ancestors 'self'"
    assert headers["x-frame-options"] == "SAMEORIGIN"


def test_no_page_of_ours_can_be_framed_by_another_port(machine: Server, browser: Any) -> None:
    """The landing page (header E-STOP, token prompt, the console frame) refuses every framer;
    so does every other page: the strict policy and DENY on all but viser's own page."""
    html = f'<html><body><iframe id="c" src="{machine.url}/" width="1000" height="700"></iframe></body></html>'
    context = browser.new_context()
    try:
        context.add_cookies(
            [{"name": COOKIE, "value": TOKEN, "url": machine.url, "httpOnly": True, "sameSite": "Strict"}]
        )
        with _foreign_page(html) as other:
            page = context.new_page()
            page.goto(f"{other}/")
            estop = page.frame_locator("#c").locator("#estop")
            with contextlib.suppress(PlaywrightTimeout):
                estop.wait_for(timeout=RENDER_WAIT_MS)
            assert estop.count() == 0
            assert page.frame_locator("#c").locator("#viser").count() == 0
    finally:
        context.close()
    for path in ("/", "/api/state", "/docs", "/assets/console.js", "/healthz"):
        headers = machine.get(path).headers
        assert headers["x-frame-options"] == "DENY", path
        policy = headers["content-security-policy"]
        assert "frame-ancestors 'none'" in policy and "script-src 'self'" in policy, (path, policy)
        assert "unsafe-inline" not in policy


# ---- the door itself, in this process ------------------------------------------------------


def test_the_door_is_installed_on_this_visers_serve_call() -> None:
    """Fails loudly when viser changes how it starts its websockets server (see server.console.door)."""
    assert viser.__version__ == VISER_VERSION
    original = ws_server.serve
    server, upstream = start_viser("127.0.0.1", 0, verbose=False)
    try:
        assert ws_server.serve is original  # the replacement lasted only while viser started
        assert knock(upstream.port, None) == http.HTTPStatus.FORBIDDEN
        assert knock(upstream.port, "wrong") == http.HTTPStatus.FORBIDDEN
        assert knock(upstream.port, upstream.secret) == http.HTTPStatus.NOT_FOUND  # past the door: viser's 404
        assert len(upstream.secret) >= 43  # 32 random bytes, URL-safe base64
    finally:
        server.stop()
    again, other = start_viser("127.0.0.1", 0, verbose=False)
    try:
        assert other.secret != upstream.secret  # a new secret at every start
        assert knock(other.port, upstream.secret) == http.HTTPStatus.FORBIDDEN
    finally:
        again.stop()


def test_without_the_door_the_crafted_click_presses_a_button() -> None:
    """The threat these tests guard against, on a plain viser of the pinned version: any client of
    its port presses any button (a disabled one too), no browser and no credential needed."""
    plain = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        pressed = threading.Event()
        button = plain.gui.add_button("Enable", disabled=True)
        button.on_click(lambda _event: pressed.set())
        with ws_connect(
            f"ws://127.0.0.1:{plain.get_port()}", subprotocols=[SUBPROTOCOL], open_timeout=OPEN_TIMEOUT_S
        ) as ws:
            _press(ws, "Enable")
            assert pressed.wait(5.0)
    finally:
        plain.stop()


def test_a_viser_that_starts_without_the_door_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    # If viser stopped calling websockets.asyncio.server.serve (here: its handler seems to come
    # from elsewhere, so the wrapper passes it through), the console must not start.
    monkeypatch.setattr("server.console.door._is_visers", lambda handler: False)
    with pytest.raises(DoorError, match="no door"):
        start_viser("127.0.0.1", 0, verbose=False)


# ---- origin_is_own on constructed requests -------------------------------------------------


def _ws(headers: dict[str, str], scheme: str = "ws") -> WebSocket:
    scope = {
        "type": "websocket",
        "scheme": scheme,
        "path": "/viser",
        "query_string": b"",
        "headers": [(k.lower().encode(), v.encode()) for k, v in headers.items()],
        "server": ("127.0.0.1", 8080),
    }

    async def never() -> Any:
        raise AssertionError("not used")

    return WebSocket(scope, never, never)


@pytest.mark.parametrize(
    ("origin", "host", "scheme", "own"),
    [
        ("http://127.0.0.1:8080", "127.0.0.1:8080", "ws", True),
        ("HTTP://Console.Example", "console.example:80", "ws", True),  # default port, case
        ("https://console.example", "console.example", "wss", True),
        ("http://127.0.0.1:8081", "127.0.0.1:8080", "ws", False),  # another port of the same host
        ("http://console.example", "console.example", "wss", False),  # scheme differs
        ("http://localhost:8080", "127.0.0.1:8080", "ws", False),
        ("null", "127.0.0.1:8080", "ws", False),
        ("http://x@127.0.0.1:8080", "127.0.0.1:8080", "ws", False),
        ("http://127.0.0.1:8080/page", "127.0.0.1:8080", "ws", False),
        ("http://127.0.0.1:notaport", "127.0.0.1:notaport", "ws", False),
        (None, "127.0.0.1:8080", "ws", False),
    ],
)
def test_origin_is_own_compares_scheme_host_and_port(origin: str | None, host: str, scheme: str, own: bool) -> None:
    headers = {"host": host} if origin is None else {"host": host, "origin": origin}
    assert origin_is_own(_ws(headers, scheme)) is own
