"""Paging, render caches and the state server, end to end (real ``arcsync serve``, loop, SQLite).

- ``/api/events`` and ``/api/runs`` walked page by page with their cursors give every row once,
  in order, even while rows are written between pages; bounds are refused at the edge (422 naming
  the field, the value and the bound);
- a cached list never hides a change: what a client just wrote (an event, a move's run) is in the
  very next answer;
- ``/api/telemetry?since_tick=`` gives the rows after a tick, none twice and none skipped;
- ``/api/state``, answered by the state server on the public port, has the document the API's own
  route renders (asked here on the API's Unix socket behind it), and the API still names the
  client's own address in its audit.
"""

from __future__ import annotations

import json
import re
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.service_harness import Server, write_config

STATE_KEYS = [
    "state",
    "braking",
    "tick",
    "t_s",
    "positions_mm",
    "desired_mm",
    "velocity_mm_s",
    "tracking_error_mm",
    "sync_error_mm",
    "command_v",
    "controller",
    "hal",
    "fault",
    "queue",
    "queue_length",
    "running_move",
    "peak_following_error_mm",
    "loop",
    "storage",
]
"""``GET /api/state``'s keys, in order, as the sim HAL's document has always had them."""
SHORT_MOVE = {"profile": "cycloidal", "duration_s": 0.2}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(write_config(tmp_path_factory.mktemp("paging")))
    try:
        assert srv.post("/api/enable").status_code == 200
        for k in range(4):  # four recorded runs, alternating targets
            move = srv.post("/api/moves", {**SHORT_MOVE, "targets_mm": [5.0 * ((k + 1) % 2)] * 3}).json()["id"]
            srv.wait_for(lambda m=move: srv.get(f"/api/moves/{m}").json()["state"] == "done", what=f"move {move}")
        for _ in range(12):  # a dozen events more
            assert srv.post("/api/stop").status_code == 200
        yield srv
    finally:
        srv.stop()


def _ids(rows: list[dict[str, Any]]) -> list[int]:
    return [int(r["id"]) for r in rows]


def test_events_forward_pages_give_every_event_once_while_new_ones_arrive(server: Server) -> None:
    seen: list[int] = []
    since = 0
    written = 0
    while True:
        page = server.get("/api/events", params={"since_id": since, "limit": 3}).json()
        if not page:
            break
        assert len(page) <= 3
        seen += _ids(page)
        since = page[-1]["id"]
        if written < 3:  # written between pages: they must show up, once, on a later page
            assert server.post("/api/stop").status_code == 200
            written += 1
    everything = _ids(server.get("/api/events", params={"limit": 10000}).json())
    assert seen == everything
    assert len(set(seen)) == len(seen) and seen == sorted(seen)


def test_events_pages_back_from_the_newest_with_before_id(server: Server) -> None:
    everything = _ids(server.get("/api/events", params={"limit": 10000}).json())
    pages: list[list[int]] = []
    before = everything[-1] + 1
    while True:
        page = _ids(server.get("/api/events", params={"before_id": before, "limit": 4}).json())
        if not page:
            break
        assert len(page) <= 4 and page == sorted(page) and page[-1] < before
        pages.append(page)
        before = page[0]
    assert [i for page in reversed(pages) for i in page] == everything
    # The newest page first: the last four events.
    assert pages[0] == everything[-4:]
    # Both cursors together: the window between them.
    window = _ids(server.get("/api/events", params={"since_id": everything[2], "before_id": everything[6]}).json())
    assert window == everything[3:6]


def test_runs_pages_with_before_id_neither_repeat_nor_skip_when_a_run_is_created(server: Server) -> None:
    everything = _ids(server.get("/api/runs", params={"limit": 1000}).json())
    assert len(everything) >= 4 and everything == sorted(everything, reverse=True)
    first = server.get("/api/runs", params={"limit": 2}).json()
    assert _ids(first) == everything[:2]
    # A run is created between the pages: with offset the next page would repeat a run; with the cursor it does not.
    move = server.post("/api/moves", {**SHORT_MOVE, "targets_mm": [2.0] * 3}).json()["id"]
    server.wait_for(lambda: server.get(f"/api/moves/{move}").json()["state"] == "done", what=f"move {move}")
    seen = _ids(first)
    while True:
        page = _ids(server.get("/api/runs", params={"limit": 2, "before_id": seen[-1]}).json())
        if not page:
            break
        seen += page
    assert seen == everything
    newest = _ids(server.get("/api/runs", params={"limit": 1}).json())
    assert newest[0] > everything[0]  # the new run heads the list; it was not in the old pages


def test_a_cached_list_shows_what_the_client_just_wrote(server: Server) -> None:
    for _ in range(3):  # warm: the same query, answered from the render cache
        events = server.get("/api/events", params={"limit": 10000}).json()
    assert server.http.post("/api/stop", headers={"User-Agent": "cache-probe"}).status_code == 200
    after = server.get("/api/events", params={"limit": 10000}).json()
    assert len(after) == len(events) + 1 and "cache-probe" in after[-1]["actor"]

    runs = _ids(server.get("/api/runs").json())
    assert _ids(server.get("/api/runs").json()) == runs
    move = server.post("/api/moves", {**SHORT_MOVE, "targets_mm": [1.0] * 3}).json()["id"]

    def recorded() -> bool:
        return server.get(f"/api/moves/{move}").json().get("run_id") is not None

    server.wait_for(recorded, what=f"move {move}'s run")  # /api/moves/{id} is not cached
    run_id = server.get(f"/api/moves/{move}").json()["run_id"]
    assert _ids(server.get("/api/runs").json())[0] == run_id  # the next list call has it


@pytest.mark.parametrize(
    ("path", "params", "field", "bound"),
    [
        ("/api/events", {"limit": 10001}, "limit", "10000"),
        ("/api/events", {"limit": 0}, "limit", "1"),
        ("/api/events", {"before_id": 0}, "before_id", "1"),
        ("/api/events", {"since_id": -1}, "since_id", "0"),
        ("/api/runs", {"limit": 1001}, "limit", "1000"),
        ("/api/runs", {"before_id": -3}, "before_id", "1"),
        ("/api/runs", {"before_id": "newest"}, "before_id", "integer"),
        ("/api/telemetry", {"since_tick": -5}, "since_tick", "0"),
        ("/api/telemetry", {"every": 0}, "every", "1"),
        ("/api/telemetry", {"seconds": "nan"}, "seconds", "finite"),
        ("/api/telemetry", {"seconds": 11}, "seconds", "10"),
    ],
)
def test_paging_bounds_are_refused_at_the_edge_naming_field_value_and_bound(
    server: Server, path: str, params: dict[str, Any], field: str, bound: str
) -> None:
    r = server.get(path, params=params)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    value = str(next(iter(params.values())))
    assert detail.startswith(f"{field}:") and repr(value) in detail and bound in detail, detail


def test_telemetry_since_tick_gives_each_row_once(server: Server) -> None:
    first = server.get("/api/telemetry", params={"seconds": 1.0, "every": 1}).json()
    last_tick = int(first["data"]["tick"][-1])
    later = server.get("/api/telemetry", params={"seconds": 1.0, "every": 1, "since_tick": last_tick}).json()
    ticks = [int(t) for t in later["data"]["tick"]]
    assert later["n"] == len(ticks) > 0
    assert ticks[0] == last_tick + 1  # no gap
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))  # none twice, none skipped
    assert later["columns"] == first["columns"]
    future = server.get("/api/telemetry", params={"since_tick": ticks[-1] + 10**9}).json()
    assert future["n"] == 0 and all(future["data"][c] == [] for c in future["columns"])


def _raw_get(sock: socket.socket, path: str) -> tuple[dict[str, str], bytes]:
    sock.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode("ascii"))
    data = b""
    while b"\r\n\r\n" not in data:
        data += sock.recv(65536)
    head, body = data.split(b"\r\n\r\n", 1)
    lines = head.decode("latin-1").split("\r\n")
    assert lines[0].startswith("HTTP/1.1 200"), lines[0]
    headers = {k.strip().lower(): v.strip() for k, v in (line.split(":", 1) for line in lines[1:])}
    while len(body) < int(headers["content-length"]):
        body += sock.recv(65536)
    return headers, body


def _api_socket(server: Server) -> str:
    found = re.search(r"Uvicorn running on unix socket (\S+)", server.read_log())
    assert found, "the API does not listen behind the state server"
    return found.group(1)


def _at_rest(server: Server) -> None:
    """Wait until no move runs or waits: the fields compared below then stay as they are."""

    def resting() -> bool:
        s = server.state()
        return s["state"] == "enabled" and s["running_move"] is None and not s["queue"] and not s["braking"]

    server.wait_for(resting, what="at rest")


def test_the_state_server_answers_the_document_the_api_renders(server: Server) -> None:
    # Compared at rest: two documents read a moment apart differ while a move ends (CI: 'moving'
    # here, 'enabled' there), and the point is that they are the same document, not the same tick.
    _at_rest(server)
    public = socket.create_connection(("127.0.0.1", server.port), timeout=10)
    behind = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    behind.settimeout(10)
    behind.connect(_api_socket(server))
    behind.sendall(b"ARCSYNC-PEER 127.0.0.1 1 127.0.0.1 2\r\n")
    try:
        for _ in range(3):  # twice on one kept-alive connection each, and again
            front_headers, front_body = _raw_get(public, "/api/state")
            api_headers, api_body = _raw_get(behind, "/api/state")
            mine, theirs = json.loads(front_body), json.loads(api_body)
            assert list(mine) == list(theirs) == STATE_KEYS
            for key in ("state", "controller", "hal", "fault", "queue", "queue_length", "running_move"):
                assert mine[key] == theirs[key], key
            assert list(mine["loop"]) == list(theirs["loop"]) and list(mine["storage"]) == list(theirs["storage"])
            assert abs(mine["tick"] - theirs["tick"]) < 1000  # the same loop, a moment apart
            drop = {"date", "content-length"}
            assert {k: v for k, v in front_headers.items() if k not in drop} == {
                k: v for k, v in api_headers.items() if k not in drop
            }
            # Compact JSON as FastAPI renders it (pydantic: no spaces, non-finite floats as null).
            assert b": " not in front_body and b", " not in front_body
        # Other requests on the same connection reach the API and come back in order.
        _headers, health = _raw_get(public, "/healthz")
        assert json.loads(health)["ok"] is True
        _headers, again = _raw_get(public, "/api/state")
        assert list(json.loads(again)) == STATE_KEYS
    finally:
        public.close()
        behind.close()


def test_the_api_still_sees_the_clients_own_address(server: Server) -> None:
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        port = sock.getsockname()[1]
        request = b"POST /api/stop HTTP/1.1\r\nHost: 127.0.0.1\r\nUser-Agent: addr-probe\r\nContent-Length: 0\r\n\r\n"
        sock.sendall(request)
        answer = b""
        while b"\r\n\r\n" not in answer:
            answer += sock.recv(65536)
        assert answer.startswith(b"HTTP/1.1 200"), answer[:80]
    stop = server.get("/api/events", params={"kind": "write", "limit": 10000}).json()[-1]
    assert stop["actor"].startswith(f"anonymous (127.0.0.1:{port};") and "addr-probe" in stop["actor"]


def test_the_api_refuses_a_unix_connection_without_its_peer_line(server: Server, tmp_path: Path) -> None:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(10)
        sock.connect(_api_socket(server))
        sock.sendall(b"GET /api/state HTTP/1.1\r\nHost: x\r\n\r\n")
        assert sock.recv(65536) == b""  # closed unanswered: only the state server may speak there
