"""The control service end to end: real uvicorn on 127.0.0.1, the real loop process, real SQLite."""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from arcsync_core.simulate import simulate
from server.config.building import build
from tests.service_harness import Server, write_config

MOVE = {"targets_mm": [30.0, 30.0, 30.0], "profile": "cycloidal", "duration_s": 1.0}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    folder = tmp_path_factory.mktemp("service")
    srv = Server(write_config(folder, sim={"fault_endpoint": True}))
    try:
        yield srv
    finally:
        srv.stop()


def ensure_disabled(srv: Server) -> None:
    state = srv.state()["state"]
    if state in ("fault", "estop"):
        assert srv.post("/api/reset").status_code == 200
    srv.post("/api/disable")
    srv.wait_for(lambda: srv.state()["state"] == "disabled", what="disabled")


def enabled(srv: Server) -> None:
    ensure_disabled(srv)
    assert srv.post("/api/enable").status_code == 200
    srv.wait_for(lambda: srv.state()["state"] == "enabled", what="enabled")


def wait_move(
    srv: Server, move_id: int, states: tuple[str, ...] = ("done",), timeout_s: float = 10.0
) -> dict[str, Any]:
    srv.wait_for(lambda: srv.get(f"/api/moves/{move_id}").json()["state"] in states, timeout_s, f"move {move_id}")
    move: dict[str, Any] = srv.get(f"/api/moves/{move_id}").json()
    return move


def snapshot(srv: Server) -> dict[str, Any]:
    s = srv.state()
    return {
        "state": s["state"],
        "queue": s["queue"],
        "gains": srv.get("/api/gains").json()["gains"],
        "n_moves": len(srv.get("/api/moves").json()),
    }


def test_starts_disabled_and_reports_the_loop(server: Server) -> None:
    s = server.state()
    assert s["state"] in ("disabled",)
    assert s["hal"] == "sim" and s["controller"] == "arc"
    assert len(s["positions_mm"]) == 3 and s["loop"]["rate_hz"] == 1000.0
    assert server.get("/metrics").text.count("arcsync_loop_period_seconds_bucket") >= 10
    assert server.get("/docs").status_code == 200


def test_a_move_reaches_its_target_and_matches_simulate(server: Server) -> None:
    enabled(server)
    r = server.post("/api/moves", MOVE)
    assert r.status_code == 202, r.text
    move_id = r.json()["id"]
    move = wait_move(server, move_id)
    assert np.allclose(server.state()["positions_mm"], 30.0, atol=0.05)
    # Same code, same plant draw (sim seed 0, trial 0): within 10 % of `arcsync simulate`.
    cfg, scenario, ctrls = build(server.config)
    sim = simulate(scenario, ctrls["arc"], 1, cfg.sim.seed).metrics.summary()
    for key in ("max_tracking_error_mm", "max_sync_error_mm", "rms_tracking_error_mm"):
        assert move["metrics"][key] == pytest.approx(sim[key], rel=0.10), key
    runs = server.get("/api/runs", params={"kind": "move"}).json()
    run = next(r for r in runs if r["params"]["move_id"] == move_id)
    assert run["state"] == "done" and run["metrics"]["estimates_in_bounds"] is True
    text = server.get(f"/api/runs/{run['id']}/trace.csv").text
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0][:4] == ["tick", "t_s", "state", "move_id"]
    assert 1500 <= len(rows) - 1 <= 1700  # 1 s move + 0.6 s settle at 1 kHz, every period recorded
    ticks = np.array([float(r[0]) for r in rows[1:]])
    assert np.all(np.diff(ticks) == 1.0)


def test_queued_move_starts_within_two_cycles_of_the_previous_end(server: Server) -> None:
    enabled(server)
    first = server.post("/api/moves", {**MOVE, "targets_mm": [10.0, 10.0, 10.0], "duration_s": 0.6}).json()["id"]
    second = server.post("/api/moves", {**MOVE, "targets_mm": [0.0, 0.0, 0.0], "duration_s": 0.6}).json()["id"]
    wait_move(server, second)
    a = server.get(f"/api/moves/{first}").json()
    b = server.get(f"/api/moves/{second}").json()
    assert 0 <= b["started_tick"] - (a["started_tick"] + 600) <= 2


def test_writes_need_the_token_and_change_nothing_without_it(server: Server) -> None:
    ensure_disabled(server)
    before = snapshot(server)
    # Arming and motion need the token; stopping does not (test_anyone_can_stop below).
    for path, body in (
        ("/api/enable", None),
        ("/api/moves", MOVE),
        ("/api/reset", None),
        ("/api/jog", {"direction": 1}),
    ):
        for headers in ({}, {"Authorization": "Bearer wrong-token-wrong-token"}, {"Authorization": "Basic x"}):
            r = server.http.post(path, json=body, headers=headers)
            assert r.status_code == 401, (path, headers, r.text)
            assert "Bearer" in r.json()["detail"]
    r = server.http.patch("/api/gains", json={"gains": {"k_v_s_mm": [1.0, 1.0, 1.0]}})
    assert r.status_code == 401
    assert snapshot(server) == before


def test_anyone_can_stop_and_estop_and_the_audit_says_who(server: Server) -> None:
    ensure_disabled(server)
    assert server.post("/api/enable").status_code == 200
    move = server.post("/api/moves", {**MOVE, "duration_s": 3.0}).json()["id"]
    server.wait_for(lambda: server.state()["state"] == "moving", what="moving")
    r = server.http.post("/api/stop", headers={"Origin": "http://127.0.0.1:9", "User-Agent": "panel-pc"})
    assert r.status_code == 200, r.text
    assert wait_move(server, move, ("aborted",))["state"] == "aborted"
    r = server.http.post("/api/estop", headers={"Authorization": "Bearer wrong-token-wrong-token"})
    assert r.status_code == 200 and server.state()["state"] == "estop"
    events = server.get("/api/events", params={"limit": 10000}).json()
    stop = next(e for e in reversed(events) if e["message"] == "stop")
    estop = next(e for e in reversed(events) if e["message"] == "estop")
    assert stop["actor"].startswith("anonymous (127.0.0.1:") and "http://127.0.0.1:9" in stop["actor"]
    assert "panel-pc" in stop["actor"]
    assert estop["actor"].startswith("anonymous")
    # Re-arming still needs the token.
    assert server.http.post("/api/reset").status_code == 401
    assert server.post("/api/reset").status_code == 200


def test_moves_refused_unless_enabled(server: Server) -> None:
    ensure_disabled(server)
    before = snapshot(server)
    r = server.post("/api/moves", MOVE)
    assert r.status_code == 409 and "disabled" in r.json()["detail"]
    assert snapshot(server) == before


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ({**MOVE, "duration_s": float("nan")}, "duration_s"),
        ({**MOVE, "duration_s": 0}, "duration_s: 0: Input should be greater than 0"),
        ({**MOVE, "duration_s": -1.0}, "duration_s: -1.0: Input should be greater than 0"),
        ({**MOVE, "targets_mm": [30.0, 30.0]}, "targets_mm: [30.0, 30.0]: List should have at least 3 items"),
        ({**MOVE, "targets_mm": [30.0, 30.0, 30.0, 1.0]}, "targets_mm"),
        ({**MOVE, "targets_mm": [30.0, 500.0, 30.0]}, "targets_mm[1]: 500.0 mm is outside the soft limits"),
        ({**MOVE, "targets_mm": ["a", 1, 2]}, "targets_mm.0"),
        ({**MOVE, "speed": 3}, "speed: 3: Extra inputs are not permitted"),
        ({**MOVE, "profile": "zigzag"}, "profile: 'zigzag'"),
        ({**MOVE, "duration_s": 0.01}, "above its limit"),
        ({"targets_mm": [1.0, 1.0, 1.0]}, "duration_s: give duration_s"),
    ],
)
def test_bad_moves_get_4xx_naming_the_field_and_change_nothing(server: Server, body: Any, message: str) -> None:
    enabled(server)
    before = snapshot(server)
    if isinstance(body.get("duration_s"), float) and np.isnan(body["duration_s"]):
        r = server.http.post(
            "/api/moves",
            content='{"targets_mm":[1,1,1],"duration_s":NaN}',
            headers={"Authorization": "Bearer test-token-0123456789abcdef", "content-type": "application/json"},
        )
    else:
        r = server.post("/api/moves", body)
    assert r.status_code == 422, r.text
    assert message in r.json()["detail"]
    assert snapshot(server) == before


def test_huge_body_is_refused(server: Server) -> None:
    r = server.http.post(
        "/api/moves",
        content=b"[" + b"1," * 100_000 + b"1]",
        headers={"Authorization": "Bearer test-token-0123456789abcdef", "content-type": "application/json"},
    )
    assert r.status_code == 413 and "limit" in r.json()["detail"]


def test_gain_update_is_validated_whole_then_applied_at_one_tick(server: Server) -> None:
    enabled(server)
    before = server.get("/api/gains").json()
    bad = {"gains": {"k_v_s_mm": [0.4, 0.4, 0.4], "kp_1_s": [40.0, -1.0, 35.0]}}
    r = server.http.patch("/api/gains", json=bad, headers={"Authorization": "Bearer test-token-0123456789abcdef"})
    assert r.status_code == 422 and "kp_1_s[1] (axis 1): -1 1/s is below its bound 0.1 1/s" in r.json()["detail"]
    assert server.get("/api/gains").json()["gains"] == before["gains"]
    good = {"gains": {"k_v_s_mm": [0.35, 0.3, 0.3]}}
    r = server.http.patch("/api/gains", json=good, headers={"Authorization": "Bearer test-token-0123456789abcdef"})
    assert r.status_code == 200, r.text
    assert r.json()["gains"]["k_v_s_mm"] == [0.35, 0.3, 0.3] and r.json()["applied_tick"] > 0
    events = server.get("/api/events", params={"kind": "write", "limit": 10000}).json()
    assert any(e["message"] == "gains of arc" and e["after"] == {"k_v_s_mm": [0.35, 0.3, 0.3]} for e in events)
    r = server.http.patch(
        "/api/gains",
        json={"gains": {"k_v_s_mm": [0.3, 0.3, 0.3]}},
        headers={"Authorization": "Bearer test-token-0123456789abcdef"},
    )
    assert r.status_code == 200


def test_estop_during_a_move_brakes_then_zeroes_the_command_and_latches(server: Server) -> None:
    """Category 1 (the reference config's): latched at once, a controlled stop within the time
    bound, then zero command for good."""
    enabled(server)
    move_id = server.post("/api/moves", {**MOVE, "duration_s": 2.0}).json()["id"]
    server.wait_for(lambda: server.state()["state"] == "moving", what="moving")
    time.sleep(0.3)
    r = server.post("/api/estop")
    assert r.status_code == 200
    estop_tick = r.json()["tick"]
    assert r.json()["braking"] is True
    s = server.state()
    assert s["state"] == "estop"
    bound = round(0.5 / 1e-3)  # safety.brake_timeout_s of the reference, in periods
    server.wait_for(lambda: server.state()["tick"] > estop_tick + bound + 50, timeout_s=5, what="time bound passed")
    assert not server.state()["braking"]
    tele = server.get("/api/telemetry", params={"seconds": 1.0, "every": 1}).json()["data"]
    ticks = np.array(tele["tick"])
    after = ticks >= estop_tick + bound + 1
    assert after.any()
    for axis in range(3):
        assert np.all(np.array(tele[f"command_v_{axis}"])[after] == 0.0)
        # At rest when the torque went: the reference stopped (the velocity is the measured one).
        assert abs(tele[f"velocity_mm_s_{axis}"][-1]) < 2.0
    assert wait_move(server, move_id, ("aborted",))["state"] == "aborted"
    assert server.post("/api/enable").status_code == 409
    assert server.post("/api/moves", MOVE).status_code == 409
    assert server.post("/api/reset").status_code == 200
    assert server.post("/api/enable").status_code == 200
    runs = server.get("/api/runs", params={"kind": "move"}).json()
    assert any(r["params"]["move_id"] == move_id and r["state"] == "aborted" for r in runs)


@pytest.mark.parametrize(
    ("fault", "code"),
    [
        ({"kind": "encoder_jump", "axis": 1, "jump_mm": 2.0}, "following_error"),
        ({"kind": "feedback_loss"}, "feedback_loss"),
        ({"kind": "drive_fault", "axis": 2}, "drive_fault"),
        ({"kind": "stuck_axis", "axis": 0}, "following_error"),
    ],
)
def test_injected_faults_trip_stop_all_axes_and_leave_an_event_and_trace(
    tmp_path: Path, fault: dict[str, Any], code: str
) -> None:
    # A fresh server each: an encoder jump or a stuck axis persists in the sim HAL, as in a machine.
    server = Server(write_config(tmp_path, sim={"fault_endpoint": True}))
    try:
        _fault_case(server, fault, code)
    finally:
        server.stop()


def _fault_case(server: Server, fault: dict[str, Any], code: str) -> None:
    enabled(server)
    server.post("/api/moves", {**MOVE, "targets_mm": [20.0, 20.0, 20.0]})
    server.wait_for(lambda: server.state()["state"] == "moving", what="moving")
    time.sleep(0.2)
    since = server.get("/api/events", params={"limit": 10000}).json()[-1]["id"]
    assert server.post("/api/sim/faults", fault).status_code == 200
    server.wait_for(lambda: server.state()["state"] == "fault", timeout_s=5, what="fault")
    s = server.state()
    assert s["fault"]["code"] == code
    assert s["command_v"] == [0.0, 0.0, 0.0]

    def trips() -> list[dict[str, Any]]:
        found: list[dict[str, Any]] = server.get("/api/events", params={"since_id": since, "kind": "trip"}).json()
        return found

    server.wait_for(lambda: bool(trips()), timeout_s=3, what="the trip event")
    trip = trips()
    assert trip and trip[0]["detail"]["code"] == code
    trace_run = server.get(f"/api/runs/{trip[0]['run_id']}").json()
    assert trace_run["kind"] == "trip" and trace_run["n_samples"] >= 200
    assert server.post("/api/enable").status_code == 409  # latched until reset


def test_kill_9_during_a_move_restarts_disabled_with_history(tmp_path: Path) -> None:
    config = write_config(tmp_path)
    srv = Server(config)
    try:
        enabled(srv)
        first = srv.post("/api/moves", {**MOVE, "duration_s": 0.8}).json()["id"]
        wait_move(srv, first)
        long = srv.post("/api/moves", {**MOVE, "targets_mm": [0.0, 0.0, 0.0], "duration_s": 4.0}).json()["id"]
        srv.wait_for(lambda: srv.state()["state"] == "moving", what="moving")
        time.sleep(1.5)
        kill_tick = srv.state()["tick"]
        events_before = len(srv.get("/api/events", params={"limit": 10000}).json())
        srv.kill9()
    finally:
        srv.stop()
    srv = Server(config)
    try:
        assert srv.state()["state"] == "disabled"
        runs = {r["params"]["move_id"]: r for r in srv.get("/api/runs", params={"kind": "move"}).json()}
        assert runs[first]["state"] == "done"
        interrupted = runs[long]
        assert interrupted["state"] == "interrupted"
        rows = list(csv.reader(io.StringIO(srv.get(f"/api/runs/{interrupted['id']}/trace.csv").text)))
        last_tick = float(rows[-1][0])
        assert last_tick >= kill_tick - 1000, "the trace must reach to within 1 s of the kill"
        assert len(srv.get("/api/events", params={"limit": 10000}).json()) >= events_before
    finally:
        srv.stop()


def test_telemetry_websocket_rate_fields_and_bad_messages(server: Server) -> None:
    import json

    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{server.port}/api/telemetry/ws") as ws:
        ws.send(json.dumps({"rate_hz": 1000}))
        reply = json.loads(ws.recv(timeout=2))
        while "error" not in reply:  # samples may already be on their way
            reply = json.loads(ws.recv(timeout=2))
        assert "rate_hz: 1000: Input should be less than or equal to 100" in reply["error"]
        ws.send("not json")
        reply = json.loads(ws.recv(timeout=2))
        while "error" not in reply:
            reply = json.loads(ws.recv(timeout=2))
        ws.send(json.dumps({"rate_hz": 50, "fields": ["measured_mm", "sync_error_mm"]}))
        start = time.monotonic()
        samples = []
        while time.monotonic() - start < 1.0:
            message = json.loads(ws.recv(timeout=2))
            if "tick" in message and "measured_mm" in message:
                samples.append(message)
        assert 30 <= len(samples) <= 70, len(samples)
        assert set(samples[-1]) == {"tick", "t_s", "state", "measured_mm", "sync_error_mm"}
        assert samples[-1]["tick"] > samples[0]["tick"]


def test_experiment_runs_offline_with_progress_and_a_comparison(server: Server) -> None:
    bad = server.post("/api/experiments", {"controllers": ["arc"], "trials": 0})
    assert bad.status_code == 422 and "trials: 0: Input should be greater than or equal to 1" in bad.json()["detail"]
    r = server.post("/api/experiments", {"controllers": ["ac", "arc"], "trials": 20, "seed": 3})
    assert r.status_code == 202, r.text
    exp_id = r.json()["id"]
    assert server.post("/api/experiments", {"trials": 1}).status_code == 409
    server.wait_for(lambda: server.get(f"/api/experiments/{exp_id}").json()["state"] == "done", 60, "experiment")
    exp = server.get(f"/api/experiments/{exp_id}").json()
    assert exp["progress"] == 1.0 and set(exp["results"]) == {"ac", "arc"}
    # The same numbers as the CLI's batch on the same seed.
    _, scenario, ctrls = build(server.config)
    arc = simulate(scenario, ctrls["arc"], 20, 3, record_trials=0).metrics.summary()
    assert exp["comparison"]["max_tracking_error_mm"]["arc"] == pytest.approx(arc["max_tracking_error_mm"])
    assert exp["comparison"]["estimates_in_bounds"]["arc"] is True
    assert server.get("/api/experiments/999999").status_code == 404


def test_cancel_a_queued_move_and_stop_decelerates_and_clears_the_queue(server: Server) -> None:
    enabled(server)
    # Where each axis starts: an e-stop before may have left them a little apart, and a stop ends
    # each on its own reference (the synchronisation error is taken on tracking errors).
    start = np.array(server.state()["positions_mm"])
    running = server.post("/api/moves", {**MOVE, "targets_mm": [40.0, 40.0, 40.0], "duration_s": 2.0}).json()["id"]
    queued = server.post("/api/moves", {**MOVE, "targets_mm": [0.0, 0.0, 0.0]}).json()["id"]
    third = server.post("/api/moves", {**MOVE, "targets_mm": [5.0, 5.0, 5.0]}).json()["id"]
    r = server.http.delete(f"/api/moves/{queued}", headers={"Authorization": "Bearer test-token-0123456789abcdef"})
    assert r.status_code == 200 and r.json()["state"] == "aborted"
    assert server.get(f"/api/moves/{queued}").json()["state"] == "aborted"
    r = server.http.delete(f"/api/moves/{running}", headers={"Authorization": "Bearer test-token-0123456789abcdef"})
    assert r.status_code == 409  # a running move is stopped, not cancelled
    server.wait_for(lambda: server.state()["state"] == "moving", what="moving")
    time.sleep(0.8)  # mid-move, near peak velocity
    assert server.post("/api/stop").status_code == 200
    assert wait_move(server, third, ("aborted",))["state"] == "aborted"
    server.wait_for(lambda: server.state()["state"] == "enabled", timeout_s=3, what="stopped")
    s = server.state()
    # Decelerated under control: still enabled (not a trip), short of the target, all axes together.
    assert s["fault"] is None
    assert all(10.0 < x < 39.0 for x in s["positions_mm"])
    travelled = np.array(s["positions_mm"]) - start
    assert np.ptp(travelled) < 0.5 and np.ptp(s["positions_mm"]) < np.ptp(start) + 0.1, (start, s["positions_mm"])
    assert wait_move(server, running, ("aborted",))["reason"] == "stopped"


def test_controller_switch_only_at_standstill_and_estimates_with_boxes(server: Server) -> None:
    enabled(server)
    auth = {"Authorization": "Bearer test-token-0123456789abcdef"}
    server.post("/api/moves", {**MOVE, "targets_mm": [10.0, 10.0, 10.0]})
    server.wait_for(lambda: server.state()["state"] == "moving", what="moving")
    r = server.http.put("/api/controller", json={"controller": "pid"}, headers=auth)
    assert r.status_code == 409 and "standstill" in r.json()["detail"]
    server.wait_for(lambda: server.state()["state"] == "enabled", what="move end")
    est = server.get("/api/estimates").json()
    assert est["controller"] == "arc" and np.array(est["estimates"]).shape == (3, 3)
    lo, hi, x = np.array(est["theta_min"]), np.array(est["theta_max"]), np.array(est["estimates"])
    assert np.all((lo <= x) & (x <= hi))
    r = server.http.put("/api/controller", json={"controller": "pid"}, headers=auth)
    assert r.status_code == 200 and server.state()["controller"] == "pid"
    assert server.get("/api/estimates").json()["estimates"] is None
    assert server.http.put("/api/controller", json={"controller": "arc"}, headers=auth).status_code == 200


def test_generated_token_is_owner_only_and_printed_once(tmp_path: Path, root: Path) -> None:
    import os
    import subprocess
    import sys

    config = write_config(tmp_path)
    env = {k: v for k, v in os.environ.items() if k != "ARCSYNC_TOKEN"}
    code = (
        "import sys; from pathlib import Path; from server.auth import load_or_create_token; "
        "print(load_or_create_token(Path(sys.argv[1])))"
    )
    outs = [
        subprocess.run(
            [sys.executable, "-c", code, str(tmp_path / "data")],
            env=env,
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        )
        for _ in range(2)
    ]
    token_file = tmp_path / "data" / "token"
    assert oct(token_file.stat().st_mode & 0o777) == "0o600"
    assert outs[0].stdout == outs[1].stdout and len(outs[0].stdout.strip()) >= 32
    assert "generated the write token" in outs[0].stderr and outs[1].stderr == ""
    # A non-loopback bind without ARCSYNC_TOKEN is refused before anything starts.
    refused = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--config", str(config), "--host", "0.0.0.0", "--port", "0"],
        env=env,
        cwd=root,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert refused.returncode == 2 and "not a loopback address" in refused.stderr


def test_sync_error_trip(tmp_path: Path) -> None:
    server = Server(write_config(tmp_path, sim={"fault_endpoint": True}, safety={"sync_error_trip_mm": 0.3}))
    try:
        enabled(server)
        server.post("/api/moves", {**MOVE, "targets_mm": [20.0, 20.0, 20.0]})
        server.wait_for(lambda: server.state()["state"] == "moving", what="moving")
        time.sleep(0.4)  # near peak speed: the following-error limit is wide, the sync limit is not
        server.post("/api/sim/faults", {"kind": "encoder_jump", "axis": 0, "jump_mm": 0.6})
        server.wait_for(lambda: server.state()["state"] == "fault", timeout_s=3, what="fault")
        assert server.state()["fault"]["code"] == "sync_error"
    finally:
        server.stop()


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ('{"direction": 1, "speed_mm_s": NaN}', "speed_mm_s: nan: Input should be a finite number"),
        ('{"direction": 1, "speed_mm_s": -5}', "speed_mm_s: -5: Input should be greater than 0"),
        ('{"direction": 1, "speed_mm_s": 1e9}', "speed_mm_s: 1000000000.0: Input should be less than or equal to 50"),
        ('{"direction": 1, "hold_s": Infinity}', "hold_s: inf: Input should be a finite number"),
        ('{"speed_mm_s": 5}', "direction: Field required"),
        ('{"direction": 1, "axis": 0}', "axis: 0: Extra inputs are not permitted"),
        ('{"direction": 2}', "direction: 2: Input should be less than or equal to 1"),
        ('{"direction": -2}', "direction: -2: Input should be greater than or equal to -1"),
        ('{"direction": true}', "direction: True: Input should be a valid integer (got boolean)"),
    ],
)
def test_bad_jogs_get_422_naming_the_field_and_move_nothing(server: Server, raw: str, message: str) -> None:
    enabled(server)
    before = snapshot(server)
    r = server.http.post(
        "/api/jog",
        content=raw,
        headers={"Authorization": "Bearer test-token-0123456789abcdef", "content-type": "application/json"},
    )
    assert r.status_code == 422, r.text
    assert message in r.json()["detail"]
    state = server.get("/api/state").json()
    assert state["state"] == "enabled" and state["running_move"] is None
    assert snapshot(server) == before


@pytest.mark.parametrize(
    ("raw", "status", "message"),
    [
        ("{}", 422, "token: Field required"),
        ('{"token": ""}', 422, "token: '': String should have at least 1 character"),
        ('{"token": "x", "user": "me"}', 422, "user: 'me': Extra inputs are not permitted"),
        ('{"token": NaN}', 422, "token: nan: Input should be a valid string"),
        ('{"token": "' + "y" * 600 + '"}', 422, "String should have at most 512 characters"),
        ('{"token": "wrong-token-000000000000"}', 401, "not the write token"),
    ],
)
def test_bad_session_bodies_are_refused_and_set_no_cookie(server: Server, raw: str, status: int, message: str) -> None:
    r = server.http.post("/api/session", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == status, r.text
    assert message in r.json()["detail"]
    assert "set-cookie" not in r.headers
