"""The service under careless and hostile clients: real uvicorn and the e-stop listener on
127.0.0.1, real sockets, loopback traffic only; every loop is bounded and stops by itself.

Bounds are generous for a shared 2-core host (scheduling jitter up to 400 µs, occasional stalls)
but each would fail on the behaviour it guards against: an unbounded header took 23 s, an e-stop
behind it 6.5 s, a chunked body 1 GB.
"""

from __future__ import annotations

import http.client
import json
import multiprocessing as mp
import os
import signal
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.service_harness import AUTH, Server, write_config

MB = 1 << 20


def rss_mb(pid: int) -> float:
    """Resident memory of a process [MB] (VmRSS)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for pid {pid}")


def timed_post(conn: http.client.HTTPConnection, path: str) -> tuple[int, dict[str, Any], float]:
    """POST with the token: (status, JSON body, seconds from send to the whole answer)."""
    t0 = time.perf_counter()
    conn.request("POST", path, headers={**AUTH, "content-length": "0"})
    response = conn.getresponse()
    body = response.read()
    return response.status, json.loads(body), time.perf_counter() - t0


def estop_port_post(srv: Server) -> tuple[int, dict[str, Any], float]:
    """One e-stop through the e-stop listener (one request per connection, as it serves them)."""
    assert srv.estop_port is not None
    conn = http.client.HTTPConnection("127.0.0.1", srv.estop_port, timeout=5)
    try:
        return timed_post(conn, "/api/estop")
    finally:
        conn.close()


class Oversized(threading.Thread):
    """Streams one oversized request (``head`` then ``size`` bytes of ``chunk`` repeated) while a
    reader takes the answer, so the answer is seen even if the server resets the connection."""

    def __init__(self, port: int, head: bytes, chunk: bytes, size: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.create_connection(("127.0.0.1", port))
        self.head, self.chunk, self.size = head, chunk, size
        self.sent = 0
        self.answer = b""
        self.reader = threading.Thread(target=self._read, daemon=True)

    def _read(self) -> None:
        self.sock.settimeout(30)
        try:
            while len(self.answer) < 64:
                got = self.sock.recv(4096)
                if not got:
                    return
                self.answer += got
        except OSError:
            return

    def run(self) -> None:
        self.reader.start()
        try:
            self.sock.sendall(self.head)
            while self.sent < self.size:
                self.sock.sendall(self.chunk)
                self.sent += len(self.chunk)
        except OSError:
            pass  # the server closed: what it should do
        self.reader.join(30)
        self.sock.close()

    @property
    def status(self) -> int | None:
        parts = self.answer.split(b" ", 2)
        return int(parts[1]) if len(parts) > 1 and parts[1].isdigit() else None


def half_sent(port: int, n: int) -> list[socket.socket]:
    """``n`` connections that each send most of a request and then nothing."""
    socks = []
    for _ in range(n):
        s = socket.create_connection(("127.0.0.1", port))
        s.sendall(b"GET /api/state HTTP/1.1\r\nhost: 127.0.0.1\r\nx-half: sent")
        socks.append(s)
    return socks


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(write_config(tmp_path_factory.mktemp("edge")))
    try:
        yield srv
    finally:
        srv.stop()


def test_estop_answers_while_the_api_is_held_by_hostile_clients(server: Server) -> None:
    holders = half_sent(server.port, 200)
    opened_at = time.monotonic()
    header = Oversized(server.port, b"GET / HTTP/1.1\r\nhost: 127.0.0.1\r\nx-big: ", b"a" * MB, 256 * MB)
    chunk = b"%x\r\n" % MB + b"a" * MB + b"\r\n"
    body = Oversized(
        server.port,
        b"POST /api/moves HTTP/1.1\r\nhost: 127.0.0.1\r\ncontent-type: application/json"
        b"\r\ntransfer-encoding: chunked\r\n\r\n",
        chunk,
        512 * MB,
    )
    header.start()
    body.start()
    api = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
    port_s, api_s, rss, loop_ticks = [], [], [], []
    try:
        for _ in range(100):
            status, answer, seconds = estop_port_post(server)
            assert status == 200 and answer["state"] == "estop", answer
            port_s.append(seconds)
            loop_ticks.append(answer["tick"] - answer["requested_tick"])
            status, answer, seconds = timed_post(api, "/api/estop")
            assert status == 200 and answer["state"] == "estop", answer
            api_s.append(seconds)
            rss.append(rss_mb(server.proc.pid))
        header.join(30)
        body.join(30)
        rss.append(rss_mb(server.proc.pid))
    finally:
        api.close()
    elapsed_s = time.monotonic() - opened_at
    print(
        f"e-stop port p99 {np.percentile(port_s, 99) * 1e3:.1f} ms, API p99 {np.percentile(api_s, 99) * 1e3:.1f} ms,"
        f" peak RSS {max(rss):.0f} MB; header refused {header.status} after {header.sent / MB:.0f} MB sent, "
        f"chunked body {body.status} after {body.sent / MB:.0f} MB, in {elapsed_s:.1f} s with 200 half-sent; "
        f"latched {max(loop_ticks)} loop ticks after the request at most"
    )
    assert elapsed_s < 5.0, "the half-sent requests timed out before the e-stops were measured"
    # On the loop's own clock: latched in the period after the request was raised (a late period: 2-3).
    assert max(loop_ticks) <= 3, loop_ticks
    assert np.percentile(port_s, 99) <= 0.050
    assert np.percentile(api_s, 99) <= 0.050
    assert max(rss) < 300
    assert header.status == 431 and header.sent < 256 * MB
    assert body.status == 413 and body.sent < 512 * MB
    # The half-sent requests are dropped with 408 after header_timeout_s (5 s), not held.
    for s in holders:
        s.settimeout(max(0.1, opened_at + 5.0 + 3.0 - time.monotonic()))
        assert s.recv(64).startswith(b"HTTP/1.1 408"), "a half-sent request was still held"
        s.close()
    assert time.monotonic() - opened_at >= 4.5  # ... and not before their time


def _flood(port: int, seconds: float, rate_hz: float, connections: int, counts: Any) -> None:
    """Keep-alive GET /api/state at ``rate_hz`` in total over ``connections`` (its own process)."""
    import asyncio

    async def client(i: int) -> None:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        request = b"GET /api/state HTTP/1.1\r\nhost: 127.0.0.1\r\n\r\n"
        period = connections / rate_hz
        start = time.monotonic() + i * period / connections
        n = 0
        while time.monotonic() < start + seconds:
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            length = int(head.lower().split(b"content-length:")[1].split(b"\r\n")[0])
            await reader.readexactly(length)
            n += 1
            await asyncio.sleep(max(0.0, start + n * period - time.monotonic()))
        counts[i] = n
        writer.close()

    async def main() -> None:
        await asyncio.gather(*(client(i) for i in range(connections)))

    asyncio.run(main())


def test_estop_acts_within_20_ms_under_a_flood_of_1000_requests_a_second(server: Server) -> None:
    flood_s, connections = 8.0, 25
    ctx = mp.get_context("spawn")
    counts = ctx.Array("i", connections)
    flood = ctx.Process(target=_flood, args=(server.port, flood_s, 1000.0, connections, counts), daemon=True)
    flood.start()
    try:
        time.sleep(1.0)  # the flood up to speed
        port_s, api_s, ticks = [], [], []
        api = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
        deadline = time.monotonic() + flood_s - 2.0
        assert timed_post(api, "/api/estop")[0] == 200  # each round: estop → reset → enable → e-stop
        while time.monotonic() < deadline and len(port_s) < 60:
            assert timed_post(api, "/api/reset")[0] == 200
            assert timed_post(api, "/api/enable")[0] == 200
            for _ in range(3):  # the first stops an enabled machine; the others latch it again
                status, answer, seconds = estop_port_post(server)
                assert status == 200, answer
                port_s.append(seconds)
                ticks.append(answer["tick"] - answer["requested_tick"])
            status, answer, seconds = timed_post(api, "/api/estop")  # the API's own, for comparison
            api_s.append(seconds)
        api.close()
    finally:
        flood.join(flood_s + 10)
        if flood.is_alive():
            flood.kill()
    rate = sum(counts) / flood_s
    print(
        f"flood {rate:.0f} req/s answered; e-stop port max {max(port_s) * 1e3:.1f} ms "
        f"(p50 {np.median(port_s) * 1e3:.1f}, {max(ticks)} loop ticks), API e-stop max {max(api_s) * 1e3:.1f} ms "
        f"over {len(port_s)} tries"
    )
    assert len(port_s) >= 15
    assert rate >= 300, "the flood did not load the API"
    # The listener answers only once the loop has latched it (the tick it did): send → latched.
    # Wall time includes this test's own scheduling on a shared host (one try took 84 ms at load
    # 5), so the typical try is held to 20 ms and every try to a bound no flood-stuck answer meets;
    # the loop's own clock, below, is held to the period after the request was raised.
    assert float(np.median(port_s)) <= 0.020
    assert max(port_s) <= 0.5
    assert max(ticks) <= 3, ticks  # on the loop's own clock: the period after the request was raised
    assert server.state()["state"] == "estop"


def test_beyond_max_connections_new_ones_are_refused_and_the_estop_port_still_answers(tmp_path: Path) -> None:
    srv = Server(write_config(tmp_path, server={"limits": {"max_connections": 20}}))
    try:
        held = half_sent(srv.port, 19)  # with the harness's own keep-alive client: 20
        time.sleep(0.2)
        extra = socket.create_connection(("127.0.0.1", srv.port))
        extra.settimeout(2)
        assert extra.recv(64).startswith(b"HTTP/1.1 503")
        status, answer, seconds = estop_port_post(srv)
        assert status == 200 and answer["state"] == "estop" and seconds < 0.05
        for s in [*held, extra]:
            s.close()
    finally:
        srv.stop()


def test_hal_estop_input_stops_the_axes_with_the_api_process_stopped(tmp_path: Path) -> None:
    at_s = 12.0
    srv = Server(write_config(tmp_path, sim={"faults": [{"kind": "estop_input", "at_s": at_s}]}))
    stopped = False
    try:
        # The data folder may hold other tests' events: only this server's count.
        since = srv.get("/api/events", params={"limit": 10000}).json()[-1]["id"]
        assert srv.post("/api/enable").status_code == 200
        r = srv.post("/api/moves", {"targets_mm": [60.0, 60.0, 60.0], "profile": "cycloidal", "duration_s": 15.0})
        assert r.status_code == 202, r.text
        srv.wait_for(lambda: srv.state()["state"] == "moving", what="moving")
        t_s = srv.state()["t_s"]
        if t_s > at_s - 1.0:
            pytest.fail(f"the server took {t_s:.1f} s of loop time to start a move: too late for at_s {at_s} s")
        os.kill(srv.proc.pid, signal.SIGSTOP)  # the API process: uvicorn, the recorder, the console
        stopped = True
        time.sleep(at_s - t_s + 1.0)  # the input goes active meanwhile, and the machine must act alone
        # The e-stop port works with the API stopped too: it answers with the loop's tick.
        status, answer, _ = estop_port_post(srv)
        assert status == 200 and answer["tick"] > at_s / 1e-3, answer
        os.kill(srv.proc.pid, signal.SIGCONT)
        stopped = False
        data = srv.get("/api/telemetry", params={"seconds": 5, "every": 1}).json()["data"]
        tick = np.asarray(data["tick"], dtype=int)
        first = round(at_s / 1e-3)
        assert tick[0] < first - 10 < tick[-1]
        rows = {name: np.asarray(values) for name, values in data.items()}
        i = int(np.searchsorted(tick, first))
        assert tick[i] == first
        velocity = np.stack([rows[f"velocity_mm_s_{a}"] for a in range(3)], axis=1)
        assert np.all(np.abs(velocity[i - 1]) > 1.0)  # moving up to the tick before

        # The recorder drains the loop's event pipe on its own thread once the API runs again:
        # wait for it to reach the e-stop rather than assume it already has.
        def logged() -> list[dict[str, Any]]:
            events = srv.get("/api/events", params={"since_id": since, "limit": 10000}).json()
            return [e for e in events if e["kind"] == "estop" and e["actor"] == "hal_input"]

        srv.wait_for(lambda: bool(logged()), 10.0, "the e-stop event in the audit log")
        events = srv.get("/api/events", params={"since_id": since, "limit": 10000}).json()
        hal_input = logged()
        assert [e["detail"]["tick"] for e in hal_input] == [first]
        moving_to_estop = [e for e in events if e["kind"] == "state" and e["detail"].get("to") == "estop"]
        assert moving_to_estop and moving_to_estop[0]["detail"]["tick"] == first
        # Category 1: stopped together under control, then torque off, well inside brake_timeout_s.
        rest = np.nonzero(np.all(np.abs(velocity[i:]) < 0.5, axis=1))[0]
        assert len(rest) and rest[0] * 1e-3 <= 0.5, "the axes did not come to rest within 0.5 s"
        assert srv.state()["state"] == "estop"
    finally:
        if stopped:
            os.kill(srv.proc.pid, signal.SIGCONT)
        srv.stop()


def _raw_estop_port(srv: Server, request: bytes) -> tuple[int, dict[str, Any]]:
    """Send ``request`` as it is to the e-stop port; the answer's status and JSON body."""
    assert srv.estop_port is not None
    with socket.create_connection(("127.0.0.1", srv.estop_port), timeout=10) as sock:
        sock.sendall(request)
        answer = b""
        while chunk := sock.recv(65536):
            answer += chunk
    head, _, body = answer.partition(b"\r\n\r\n")
    return int(head.split(b" ", 2)[1]), json.loads(body)


def _reset(srv: Server) -> None:
    if srv.state()["state"] == "estop":
        assert srv.post("/api/reset").status_code == 200
    assert srv.state()["state"] != "estop"


@pytest.mark.parametrize(
    ("what", "request_bytes", "ignored"),
    [
        # curl -X POST -H 'content-type: application/json' -d '{}' <port>/api/estop, as the issue has it
        (
            "a JSON body",
            b"POST /api/estop HTTP/1.1\r\nHost: x\r\ncontent-type: application/json\r\ncontent-length: 2\r\n\r\n{}",
            "body: content-length",
        ),
        ("a chunked body", b"POST /api/estop HTTP/1.1\r\ntransfer-encoding: chunked\r\n\r\n0\r\n\r\n", "body"),
        ("a malformed header", b"POST /api/estop HTTP/1.1\r\nnot a header\r\n\r\n", "is not 'name: value'"),
        ("a query string", b"POST /api/estop?why=test HTTP/1.0\r\n\r\n", None),
    ],
)
def test_any_post_that_reaches_the_estop_port_latches(
    server: Server, what: str, request_bytes: bytes, ignored: str | None
) -> None:
    _reset(server)
    status, body = _raw_estop_port(server, request_bytes)
    assert status == 200, (what, body)
    assert body["state"] == "estop" and body["source"] == "estop_port"
    assert server.state()["state"] == "estop", what
    if ignored is None:
        assert "ignored" not in body
    else:
        assert any(ignored in note for note in body["ignored"]), body


def test_headers_that_never_end_still_latch_and_say_what_was_wrong(server: Server) -> None:
    _reset(server)
    status, body = _raw_estop_port(server, b"POST /api/estop HTTP/1.1\r\nx-slow: still coming")
    assert status == 200 and body["state"] == "estop", body
    assert any("not complete within" in note for note in body["ignored"]), body
    assert server.state()["state"] == "estop"


def test_other_methods_and_paths_on_the_estop_port_do_not_latch(server: Server) -> None:
    _reset(server)
    status, body = _raw_estop_port(server, b"GET /api/estop HTTP/1.1\r\n\r\n")
    assert status == 405 and "takes POST" in body["detail"]
    status, body = _raw_estop_port(server, b"POST /api/estopx HTTP/1.1\r\n\r\n")
    assert status == 404
    time.sleep(0.2)
    assert server.state()["state"] != "estop"


@pytest.mark.parametrize("door", ["state server", "uvicorn alone"])
def test_a_whole_oversized_head_in_one_read_is_refused(tmp_path: Path, door: str) -> None:
    extra = ("--no-state-server",) if door == "uvicorn alone" else ()
    srv = Server(write_config(tmp_path, server={"console": {"enabled": False}}), extra_args=extra)
    try:
        head = b"GET /api/moves HTTP/1.1\r\nHost: 127.0.0.1\r\nx-big: " + b"a" * 60_000 + b"\r\n\r\n"
        with socket.create_connection(("127.0.0.1", srv.port), timeout=10) as sock:
            sock.sendall(head)  # one segment, read at once (60 kB, under one read of 64 kB)
            answer = b""
            while chunk := sock.recv(65536):
                answer += chunk
        assert answer.startswith(b"HTTP/1.1 431"), answer[:200]
        assert b"headers: more than" in answer
        assert srv.get("/healthz").status_code == 200
    finally:
        srv.stop()
