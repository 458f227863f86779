"""The state server under keep-alive clients, end to end (real ``arcsync serve``, loop, SQLite).

The state server owns the public port and passes every request but ``GET /api/state`` to the API
behind it.  Each kept-alive connection has two idle timers (the state server's on the client,
uvicorn's on the state server's connection to it) and a head timeout; a request that meets one
of them at the wrong moment got no answer at all ("Server disconnected without sending a
response" in CI).  The server here runs with short limits (a head timeout of 0.5 s, a
keep-alive time of 1 s) so that every request meets them often:

- a request whose answer takes longer than the head timeout is answered, also when its body
  came in the same segment as its head (the head's deadline ran on while the API answered);
- clients that keep connections for the keep-alive time and come back around it, mixing
  requests answered by the state server and passed on, short and long, get every answer;
- a connection left idle is still closed, as uvicorn closes one.
"""

from __future__ import annotations

import json
import random
import socket
import threading
import time
from collections.abc import Callable, Iterator

import httpx
import pytest

from tests.service_harness import AUTH, TOKEN, Server, write_config

KEEP_ALIVE_S = 1
HEADER_TIMEOUT_S = 0.5
STRESS_S = 10.0
"""How long the clients of the stress run [s]."""
IDENTIFY = {"n_strokes": 2}
"""The shortest identification: several seconds, many head timeouts long."""


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    folder = tmp_path_factory.mktemp("state-server")
    limits = {"keep_alive_timeout_s": KEEP_ALIVE_S, "header_timeout_s": HEADER_TIMEOUT_S}
    srv = Server(write_config(folder, server={"limits": limits, "console": {"enabled": False}}))
    try:
        yield srv
    finally:
        srv.stop()


def _answer(sock: socket.socket) -> tuple[int, bytes]:
    """One whole answer read from ``sock``: (status, body); (0, b"") if it closed before one."""
    data = b""
    while b"\r\n\r\n" not in data:
        got = sock.recv(65536)
        if not got:
            return 0, b""
        data += got
    head, body = data.split(b"\r\n\r\n", 1)
    lines = head.decode("latin-1").split("\r\n")
    length = next(int(v) for k, _, v in (line.partition(":") for line in lines[1:]) if k.lower() == "content-length")
    while len(body) < length:
        got = sock.recv(65536)
        if not got:
            return 0, b""
        body += got
    return int(lines[0].split(" ")[1]), body


def test_a_long_post_whose_body_came_with_its_head_is_answered(server: Server) -> None:
    server.enable()
    body = json.dumps(IDENTIFY).encode()
    request = (
        f"POST /api/identify HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKEN}\r\n"
        f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n"
    ).encode() + body
    with socket.create_connection(("127.0.0.1", server.port), timeout=120) as sock:
        sock.sendall(request)  # one segment: the state server reads head and body at once
        status, answer = _answer(sock)
        assert status == 200, answer[:300]
        assert len(json.loads(answer)["result"]["axes"]) == 3
        # The connection is still good for the next request, answered by the state server.
        sock.sendall(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        status, answer = _answer(sock)
        assert status == 200 and json.loads(answer)["state"] == "enabled"


def test_an_idle_connection_is_closed(server: Server) -> None:
    with socket.create_connection(("127.0.0.1", server.port), timeout=30) as sock:
        sock.sendall(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        assert _answer(sock)[0] == 200
        assert sock.recv(65536) == b""  # closed by the server, a while after the keep-alive time


def _client(url: str, seed: int, stop_at: float, failures: list[str], kinds: list[str]) -> None:
    """Requests with idle gaps around the keep-alive time on a client that keeps a connection
    that long, answered here and passed on; every one must have its answer."""
    rng = random.Random(seed)
    bad_gains = {"controller": "pid", "gains": {"kp_v_mm": [30, 1e308, 30]}}  # refused, changes nothing
    requests: dict[str, tuple[Callable[[httpx.Client], httpx.Response], int]] = {
        "state": (lambda c: c.get("/api/state"), 200),
        "gains": (lambda c: c.get("/api/gains"), 200),
        "events": (lambda c: c.get("/api/events", params={"limit": 50}), 200),
        "bad gains": (lambda c: c.patch("/api/gains", json=bad_gains, headers=AUTH), 422),
    }
    limits = httpx.Limits(keepalive_expiry=KEEP_ALIVE_S)
    with httpx.Client(base_url=url, timeout=60, limits=limits) as client:
        while time.monotonic() < stop_at:
            time.sleep(rng.choice([0.0, 0.0, 0.01, 0.2, rng.uniform(0.8, 1.2), rng.uniform(0.97, 1.03)]))
            kind = rng.choice(["state", "state", "state", "gains", "events", "bad gains"])
            ask, expected = requests[kind]
            try:
                status = ask(client).status_code
            except httpx.HTTPError as exc:
                failures.append(f"{kind}: {exc!r}")
                continue
            kinds.append(kind)
            if status != expected:
                failures.append(f"{kind}: {status}, not {expected}")


def _identifier(server: Server, stop_at: float, failures: list[str], kinds: list[str]) -> None:
    """Long POSTs (identifications) on a kept-alive connection, with gaps around the keep-alive time."""
    rng = random.Random(7)
    limits = httpx.Limits(keepalive_expiry=KEEP_ALIVE_S)
    with httpx.Client(base_url=server.url, timeout=120, limits=limits) as client:
        while time.monotonic() < stop_at:
            try:
                if client.get("/api/state").json()["state"] == "disabled":
                    client.post("/api/enable", headers=AUTH)
                time.sleep(rng.uniform(0.9, 1.1))
                status = client.post("/api/identify", json=IDENTIFY, headers=AUTH).status_code
            except httpx.HTTPError as exc:
                failures.append(f"identify: {exc!r}")
                continue
            kinds.append("identify")
            if status not in (200, 409):  # 409: the machine is not enabled (a trip on a loaded host)
                failures.append(f"identify: {status}")
            time.sleep(rng.uniform(0.95, 1.05))


def test_keep_alive_clients_coming_back_around_the_keep_alive_time_get_every_answer(server: Server) -> None:
    server.enable()
    failures: list[str] = []
    kinds: list[str] = []
    stop_at = time.monotonic() + STRESS_S
    threads = [threading.Thread(target=_identifier, args=(server, stop_at, failures, kinds))]
    for seed in range(3):
        threads.append(threading.Thread(target=_client, args=(server.url, seed, stop_at, failures, kinds)))
    for t in threads:
        t.start()
    for t in threads:
        t.join(STRESS_S + 150)
    assert not failures, failures[:20]
    assert set(kinds) == {"state", "gains", "events", "bad gains", "identify"}
    assert len(kinds) > 40
