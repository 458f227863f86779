"""Fail-safe motion through the whole service: real uvicorn on 127.0.0.1, the real loop process.

What the machine-level tests (test_failsafe.py) cannot show: refusals reach REST as 422 and the
loop stays alive, an exception inside the loop process trips ``loop_error`` with its traceback
in the event log, a stopped loop is reported as ``loop_stalled``, and the loop disables and
exits when the API process dies.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.service_harness import AUTH, Server, write_config

MOVE = {"targets_mm": [30.0, 30.0, 30.0], "profile": "cycloidal", "duration_s": 1.0}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    folder = tmp_path_factory.mktemp("failsafe")
    srv = Server(write_config(folder, sim={"fault_endpoint": True}))
    try:
        yield srv
    finally:
        srv.stop()


def loop_pid(srv: Server) -> int:
    """The loop process: the API process's child started by multiprocessing's spawn (not its
    resource tracker)."""
    children = Path(f"/proc/{srv.proc.pid}/task/{srv.proc.pid}/children").read_text().split()
    for pid in children:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
        if b"spawn_main" in cmdline:
            return int(pid)
    raise AssertionError(f"no loop process among {children}")


def test_a_move_the_plant_cannot_follow_is_refused_with_the_shortest_duration(server: Server) -> None:
    server.enable()
    before = server.state()
    r = server.post("/api/moves", {"targets_mm": [104.0, 104.0, 104.0], "profile": "trapezoidal", "duration_s": 1.0})
    assert r.status_code == 422, r.text
    message = r.json()["detail"]
    assert "axis 1" in message and "9 V" in message and "the shortest duration_s that passes is" in message
    after = server.state()
    assert after["queue"] == [] and after["state"] == "enabled" and before["running_move"] is None


@pytest.mark.parametrize("duration_s", [1e-200, 1e-9, 1e9])
def test_durations_outside_the_bounds_are_refused_and_the_loop_lives(server: Server, duration_s: float) -> None:
    server.enable()
    here = server.state()["positions_mm"]
    tick = server.state()["tick"]
    r = server.post("/api/moves", {"targets_mm": here, "duration_s": duration_s})
    assert r.status_code == 422 and "duration_s" in r.text, r.text
    server.wait_for(lambda: server.state()["tick"] > tick + 50, what="the loop ticking on")
    assert server.get("/healthz").status_code == 200
    assert server.state()["state"] == "enabled" and server.state()["queue"] == []


@pytest.mark.parametrize("field", ["max_velocity_mm_s", "max_acceleration_mm_s2", "max_jerk_mm_s3", "duration_s"])
def test_a_nan_planner_input_is_refused(server: Server, field: str) -> None:
    server.enable()
    limits = {
        "max_velocity_mm_s": "[50, 50, 50]",
        "max_acceleration_mm_s2": "[500, 500, 500]",
        "max_jerk_mm_s3": "[5000, 5000, 5000]",
    }
    limits[field] = "NaN" if field == "duration_s" else "[50, NaN, 50]"
    body = (
        '{"targets_mm": [10, 10, 10], "profile": "scurve", '
        + ", ".join(f'"{name}": {value}' for name, value in limits.items())
        + "}"
    )
    r = server.http.post("/api/moves", content=body, headers={"content-type": "application/json", **AUTH})
    assert r.status_code == 422 and field in r.text, r.text
    assert server.state()["queue"] == []


def test_unequal_targets_complete_within_spec(server: Server) -> None:
    server.enable()
    first = server.post("/api/moves", {**MOVE, "targets_mm": [20.0, 20.0, 20.0], "duration_s": 1.5}).json()["id"]
    server.wait_move(first)
    move_id = server.post("/api/moves", {**MOVE, "targets_mm": [40.0, 60.0, 80.0], "duration_s": 2.0}).json()["id"]
    move = server.wait_move(move_id)
    assert move["state"] == "done", move
    metrics = move["metrics"]
    assert isinstance(metrics, dict)
    assert metrics["max_tracking_error_mm"] < 0.4 and metrics["max_sync_error_mm"] < 0.2, metrics
    assert np.allclose(server.state()["positions_mm"], [40.0, 60.0, 80.0], atol=0.05)


def test_disable_mid_move_ends_at_rest_with_the_axes_together(server: Server) -> None:
    server.enable()
    together = server.post("/api/moves", {"targets_mm": [10.0, 10.0, 10.0], "duration_s": 2.5}).json()["id"]
    server.wait_move(together)
    r = server.post("/api/moves", {"targets_mm": [90.0, 90.0, 90.0], "duration_s": 2.0})
    assert r.status_code == 202, r.text
    move_id = r.json()["id"]
    server.wait_for(lambda: server.state()["state"] == "moving", what="moving")
    time.sleep(0.8)
    r = server.post("/api/disable")
    assert r.status_code == 200 and r.json()["state"] == "disabled"
    assert server.post("/api/moves", MOVE).status_code == 409  # disabled at once: no motion accepted
    server.wait_for(lambda: not server.state()["braking"], timeout_s=3, what="braking over")
    time.sleep(0.3)
    s = server.state()
    assert s["state"] == "disabled" and server.wait_move(move_id)["state"] == "aborted"
    assert np.all(np.abs(s["velocity_mm_s"]) < 1.0), s["velocity_mm_s"]
    tele = server.get("/api/telemetry", params={"seconds": 1.2, "every": 1}).json()["data"]
    spread = np.ptp(np.array([tele[f"measured_mm_{axis}"] for axis in range(3)]), axis=0)
    assert np.max(spread) < 1.0  # safety.sync_error_trip_mm of the reference
    events = server.get("/api/events", params={"limit": 10000}).json()
    assert any("braking ended" in e["message"] for e in events)


def test_an_exception_in_the_loop_trips_loop_error_with_its_traceback(server: Server) -> None:
    server.enable()
    since = server.get("/api/events", params={"limit": 10000}).json()[-1]["id"]
    move_id = server.post("/api/moves", {**MOVE, "targets_mm": [50.0, 50.0, 50.0], "duration_s": 1.5}).json()["id"]
    server.wait_for(lambda: server.state()["state"] == "moving", what="moving")
    assert server.post("/api/sim/faults", {"kind": "software_error"}).status_code == 200
    server.wait_for(lambda: server.state()["state"] == "fault", timeout_s=5, what="fault")
    s = server.state()
    assert s["fault"]["code"] == "loop_error" and "RuntimeError" in s["fault"]["message"]
    assert s["command_v"] == [0.0, 0.0, 0.0]
    assert server.wait_move(move_id)["state"] == "aborted"
    events = server.get("/api/events", params={"since_id": since, "limit": 1000}).json()
    trip = next(e for e in events if e["kind"] == "trip")
    assert "Traceback" in trip["detail"]["detail"] and "injected software error" in trip["detail"]["detail"]
    runs = server.get("/api/runs", params={"kind": "trip", "limit": 1}).json()
    assert runs[0]["params"]["code"] == "loop_error"
    # The loop lives on: it answers, and a reset re-arms.
    assert server.get("/healthz").status_code == 200
    assert server.post("/api/enable").status_code == 409
    assert server.post("/api/reset").status_code == 200
    server.enable()


def test_a_stalled_loop_is_reported_and_writes_are_refused(server: Server) -> None:
    server.enable()
    pid = loop_pid(server)
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(0.2)
        s = server.state()
        assert s["state"] == "fault" and s["fault"]["code"] == "loop_stalled", s["fault"]
        health = server.get("/healthz")
        assert health.status_code == 503 and health.json()["fault"]["code"] == "loop_stalled"
        r = server.post("/api/moves", MOVE)
        assert r.status_code == 503 and "heartbeat" in r.text
    finally:
        os.kill(pid, signal.SIGCONT)
    server.wait_for(lambda: server.get("/healthz").status_code == 200, timeout_s=5, what="healthy again")
    # The loop saw its own period last 200 ms with the axes under control: it latched the trip,
    # zeroed and disabled, and the recorder kept the last 2 s like every trip's.
    s = server.state()
    assert s["state"] == "fault" and s["fault"]["code"] == "loop_stalled", s["fault"]
    assert s["command_v"] == [0.0, 0.0, 0.0]
    server.wait_for(
        lambda: any(
            r["params"]["code"] == "loop_stalled"
            for r in server.get("/api/runs", params={"kind": "trip", "limit": 5}).json()
        ),
        5.0,
        "the trip's run",
    )
    assert server.post("/api/enable").status_code == 409
    assert server.post("/api/reset").status_code == 200


def test_the_loop_disables_and_exits_when_the_api_process_dies(tmp_path: Path) -> None:
    srv = Server(write_config(tmp_path))
    try:
        assert srv.post("/api/enable").status_code == 200
        pid = loop_pid(srv)
        srv.kill9()
        deadline = time.monotonic() + 5.0
        while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
            status = Path(f"/proc/{pid}/status").read_text() if Path(f"/proc/{pid}/status").exists() else ""
            if "State:\tZ" in status:
                break
            time.sleep(0.05)
        alive = Path(f"/proc/{pid}/status").exists() and "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
        assert not alive, "the loop process outlived the API by 5 s"
        log = srv.read_log()
        assert "is gone; disabling the HAL" in log and "HAL disabled" in log
    finally:
        srv.stop()
