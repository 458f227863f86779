"""Bounds on every write, through the real service (uvicorn on 127.0.0.1, the loop, SQLite):
out-of-range gains, the queue bound, long and slow moves, one experiment at a time, refusals in
the audit log and taking no move id, trace retention while a move records, the disk check."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service_harness import AUTH, Server, write_config

QUEUE_BOUND = 5


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    folder = tmp_path_factory.mktemp("bounds")
    srv = Server(write_config(folder, loop={"max_queued_moves": QUEUE_BOUND}))
    try:
        yield srv
    finally:
        srv.stop()


def enabled(srv: Server) -> None:
    if srv.state()["state"] in ("fault", "estop"):
        assert srv.post("/api/reset").status_code == 200
    srv.post("/api/stop")
    srv.wait_for(lambda: srv.state()["running_move"] is None and not srv.state()["queue"], 15, "standstill")
    if srv.state()["state"] != "enabled":
        assert srv.post("/api/enable").status_code == 200, srv.read_log()[-2000:]


def last_event_id(srv: Server) -> int:
    events = srv.get("/api/events", params={"limit": 10000}).json()
    return int(events[-1]["id"]) if events else 0


def refusals_since(srv: Server, since_id: int) -> list[dict[str, Any]]:
    events: list[dict[str, Any]] = srv.get("/api/events", params={"since_id": since_id, "kind": "refused"}).json()
    return events


def patch(srv: Server, raw: str) -> httpx.Response:
    return srv.http.patch("/api/gains", content=raw, headers={**AUTH, "content-type": "application/json"})


@pytest.mark.parametrize(
    ("raw", "words"),
    [
        (
            '{"controller": "pid", "gains": {"kp_v_mm": [30, 1e308, 30]}}',
            ["pid.kp_v_mm[1] (axis 1)", "1e+308 V/mm", "above its bound 1000 V/mm"],
        ),
        (
            '{"controller": "arc", "gains": {"gamma": [[4e-5, 4e-4, 2], [4e-5, 4e-4, 2], [1e308, 4e-4, 2]]}}',
            ["arc.gamma[2].theta1 (axis 2)", "1e+308", "above its bound 0.01 V·s⁴/mm³"],
        ),
        (
            '{"controller": "arc", "gains": {"k_v_s_mm": [0.3, -0.3, 0.3]}}',
            ["arc.k_v_s_mm[1] (axis 1)", "-0.3 V·s/mm", "below its bound 0.001 V·s/mm"],
        ),
        ('{"controller": "pid", "gains": {"kd_v_s_mm": [0.3, 0.3, NaN]}}', ["gains.kd_v_s_mm", "finite number"]),
    ],
)
def test_out_of_range_gains_are_refused_naming_the_bound_and_change_nothing(
    server: Server,
    raw: str,
    words: list[str],
) -> None:
    controller = "pid" if '"pid"' in raw else "arc"
    before = server.get("/api/gains", params={"controller": controller}).json()
    since = last_event_id(server)
    r = patch(server, raw)
    assert r.status_code == 422, r.text
    for word in words:
        assert word in r.json()["detail"], r.json()["detail"]
    after = server.get("/api/gains", params={"controller": controller}).json()
    assert after["gains"] == before["gains"] and after["applied_tick"] == before["applied_tick"]
    refused = refusals_since(server, since)
    assert len(refused) == 1 and refused[0]["actor"] == "api" and words[0] in refused[0]["message"]
    assert refused[0]["detail"]["status"] == 422 and "gains" in refused[0]["detail"]["body"]


def test_get_gains_exposes_the_ranges(server: Server) -> None:
    pid = server.get("/api/gains", params={"controller": "pid"}).json()
    assert pid["ranges"]["kp_v_mm"] == {"unit": "V/mm", "min": 0.0, "max": 1000.0}
    arc = server.get("/api/gains", params={"controller": "arc"}).json()
    assert arc["ranges"]["gamma"]["theta1"]["max"] == 0.01 and set(arc["ranges"]) == set(arc["gains"])


def test_the_queue_bound_refuses_the_next_move_naming_the_bound_and_changes_nothing(server: Server) -> None:
    enabled(server)
    here = server.state()["positions_mm"]
    hold = {"targets_mm": here, "duration_s": 3000.0}
    ids = []
    for _ in range(QUEUE_BOUND + 1):  # the first runs, the next QUEUE_BOUND wait
        r = server.post("/api/moves", hold)
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
    state = server.state()
    assert state["queue"] == ids[1:] and state["queue_length"] == QUEUE_BOUND
    since = last_event_id(server)
    r = server.post("/api/moves", hold)
    assert r.status_code == 409 and f"loop.max_queued_moves = {QUEUE_BOUND}" in r.json()["detail"], r.text
    assert server.state()["queue"] == ids[1:]
    refused = refusals_since(server, since)
    assert len(refused) == 1 and "max_queued_moves" in refused[0]["message"]
    assert refused[0]["detail"]["body"]["duration_s"] == 3000.0
    # The refused one took no id: the next accepted move (after a stop) follows the last accepted.
    assert server.post("/api/stop").status_code == 200
    enabled(server)
    r = server.post("/api/moves", {"targets_mm": here, "duration_s": 0.2})
    assert r.status_code == 202 and r.json()["id"] == ids[-1] + 1


def test_a_refused_move_takes_no_id_and_is_audited_with_actor_and_reason(server: Server) -> None:
    enabled(server)
    here = server.state()["positions_mm"]
    first = server.post("/api/moves", {"targets_mm": here, "duration_s": 0.2})
    assert first.status_code == 202
    since = last_event_id(server)
    outside = {"targets_mm": [30.0, 30.0, 500.0], "duration_s": 2.0}
    r = server.post("/api/moves", outside)
    assert r.status_code == 422 and "targets_mm[2]" in r.json()["detail"], r.text
    second = server.post("/api/moves", {"targets_mm": here, "duration_s": 0.2})
    assert second.status_code == 202 and second.json()["id"] == first.json()["id"] + 1
    refused = refusals_since(server, since)
    assert len(refused) == 1
    assert refused[0]["actor"] == "api" and refused[0]["message"].startswith("queue move: targets_mm[2]: 500")
    assert refused[0]["detail"]["body"]["targets_mm"] == outside["targets_mm"]
    assert all(m["id"] != first.json()["id"] + 2 for m in server.get("/api/moves").json())


def test_long_and_slow_moves_are_refused_naming_the_bound(server: Server) -> None:
    enabled(server)
    n_before = len(server.get("/api/moves").json())
    r = server.post("/api/moves", {"targets_mm": [30.0, 30.0, 30.0], "duration_s": 36_000.0})
    assert r.status_code == 422 and "duration_s" in r.json()["detail"] and "3600" in r.json()["detail"], r.text
    # Planned from limits: 30 mm at 0.01 mm/s takes 6000 s, above safety.max_move_duration_s.
    slow = {"targets_mm": [30.0, 30.0, 30.0], "max_velocity_mm_s": [0.01] * 3, "max_acceleration_mm_s2": [100.0] * 3}
    r = server.post("/api/moves", slow)
    assert r.status_code == 422 and "duration_s" in r.json()["detail"] and "3600" in r.json()["detail"], r.text
    crawl = {**slow, "max_velocity_mm_s": [1e-9, 10.0, 10.0]}
    r = server.post("/api/moves", crawl)
    assert r.status_code == 422 and "max_velocity_mm_s.0" in r.json()["detail"] and "0.01" in r.json()["detail"]
    assert len(server.get("/api/moves").json()) == n_before and server.state()["queue"] == []


def test_a_validation_refusal_at_the_edge_is_audited_with_its_body(server: Server) -> None:
    since = last_event_id(server)
    r = patch(server, '{"gains": {"kp_v_mm": [1, 2]}}')
    assert r.status_code == 422
    refused = refusals_since(server, since)
    assert len(refused) == 1 and refused[0]["actor"] == "api"
    assert refused[0]["message"].startswith("PATCH /api/gains: gains.kp_v_mm")
    assert refused[0]["detail"]["body"] == {"gains": {"kp_v_mm": [1, 2]}}


def test_unauthenticated_writes_are_audited_once_without_their_body(server: Server) -> None:
    since = last_event_id(server)
    for _ in range(30):
        r = server.post("/api/moves", {"targets_mm": [1.0, 2.0, 3.0], "duration_s": 1.0}, auth=False)
        assert r.status_code == 401
    refused = refusals_since(server, since)
    # The first of a quiet window at once, the other 29 counted into the next (10 s on): not 30.
    assert len(refused) <= 1 and all(e["actor"] == "unauthenticated" for e in refused)
    assert all("targets_mm" not in str(e) for e in refused)


CLIENTS = 8
"""Clients starting an experiment at the same instant, per round: the API runs two requests at a
time, so this keeps both of its threads inside the check-and-start together."""


def test_experiments_started_at_once_exactly_one_starts(server: Server) -> None:
    body = {"controllers": ["pid"], "trials": 1, "seed": 1}
    for _ in range(3):
        barrier = threading.Barrier(CLIENTS)
        answers: list[httpx.Response] = []
        clients = [httpx.Client(base_url=server.url, timeout=10.0) for _ in range(CLIENTS)]
        for client in clients:  # connected beforehand, so the requests leave together
            client.get("/healthz")

        def start(client: httpx.Client, barrier: threading.Barrier, answers: list[httpx.Response]) -> None:
            barrier.wait()
            answers.append(client.post("/api/experiments", json=body, headers=AUTH))

        threads = [threading.Thread(target=start, args=(c, barrier, answers)) for c in clients]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for client in clients:
            client.close()
        codes = sorted(a.status_code for a in answers)
        assert codes == [202] + [409] * (CLIENTS - 1), [a.text for a in answers]
        refused = next(a for a in answers if a.status_code == 409)
        assert "already running" in refused.json()["detail"]
        started = next(a for a in answers if a.status_code == 202).json()["id"]
        server.wait_for(
            lambda: server.get(f"/api/experiments/{started}").json()["state"] != "running",  # noqa: B023
            60,
            "experiment",
        )


# ---- storage limits, each on a server of its own -----------------------------------------
def test_retention_deletes_the_oldest_finished_runs_and_never_cuts_a_recording_one(tmp_path: Path) -> None:
    srv = Server(write_config(tmp_path, storage={"max_trace_mb": 1.0, "enforce_interval_s": 1.0}))
    try:
        enabled(srv)
        short = []
        for target in (20.0, 0.0, 20.0):  # ~0.6 MB each: 1 s of move and 0.6 s of settling
            move_id = srv.post("/api/moves", {"targets_mm": [target] * 3, "duration_s": 1.0}).json()["id"]
            srv.wait_for(
                lambda move_id=move_id: srv.get(f"/api/moves/{move_id}").json()["state"] == "done",
                15,
                "short move",
            )
            short.append(srv.get(f"/api/moves/{move_id}").json()["run_id"])
        # A long move, ~2.2 MB alone: while it records, the older runs go, it never does.
        long_id = srv.post("/api/moves", {"targets_mm": [0.0] * 3, "duration_s": 5.0}).json()["id"]
        srv.wait_for(lambda: srv.get(f"/api/moves/{long_id}").json().get("run_id") is not None, 5, "long run")
        long_run = srv.get(f"/api/moves/{long_id}").json()["run_id"]
        samples = 0
        while srv.get(f"/api/moves/{long_id}").json()["state"] != "done":
            run = srv.get(f"/api/runs/{long_run}")
            assert run.status_code == 200 and run.json()["n_samples"] >= samples
            samples = run.json()["n_samples"]
        events = srv.get("/api/events", params={"kind": "retention", "limit": 1000}).json()
        gone = [e["detail"]["run_id"] for e in events]
        assert set(short) <= set(gone) and gone.index(short[0]) < gone.index(short[1]) < gone.index(short[2])
        for e in events:
            assert e["actor"] == "retention" and "max_trace_mb = 1" in e["message"]
            assert e["detail"]["trace_bytes"] > 0 and e["detail"]["trace_rows"] > 0
            if e["detail"]["run_id"] == long_run:
                # Deleted only once finished, and then whole: 5 s of move and 0.6 s of settling.
                assert e["detail"]["state"] == "done" and e["detail"]["trace_rows"] >= 5500
        for run_id in short:
            assert srv.get(f"/api/runs/{run_id}").status_code == 404
    finally:
        srv.stop()


def test_a_nearly_full_disk_refuses_moves_and_says_so(tmp_path: Path) -> None:
    # 1 PB asked free: more than any test host's filesystem has, so the real check refuses.
    srv = Server(write_config(tmp_path, storage={"min_free_disk_mb": 1e9}))
    try:
        enabled(srv)
        state = srv.state()
        assert state["storage"]["low_disk"] is True and state["storage"]["min_free_disk_mb"] == 1e9
        assert srv.get("/healthz").json()["storage"]["low_disk"] is True
        n_before = len(srv.get("/api/moves").json())
        r = srv.post("/api/moves", {"targets_mm": [10.0] * 3, "duration_s": 1.0})
        assert r.status_code == 507, r.text
        detail = r.json()["detail"]
        assert "MB free" in detail and "storage.min_free_disk_mb = 1e+09 MB" in detail
        assert len(srv.get("/api/moves").json()) == n_before and srv.state()["queue"] == []
        assert srv.state()["running_move"] is None
        refused = srv.get("/api/events", params={"kind": "refused"}).json()
        assert refused[-1]["detail"]["status"] == 507 and refused[-1]["actor"] == "api"
    finally:
        srv.stop()
