"""Identification on the live machine: the real server, loop process, sim HAL and SQLite.

The sim HAL's plant is a random draw (``sim.seed``) whose truth the test computes the same way
the HAL does, so the fitted values can be checked against it; then ARC, built from the config
file the apply wrote, runs 100 trials on that plant.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from arcsync_core.plant import PlantTruth
from server.bench.identify import arc_on_plant
from server.config.building import build
from server.hal.sim import SimHal
from tests.service_harness import AUTH, Server, write_config

SEED = 11  # the sim HAL's plant draw
N_TRIALS = 100


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    folder = tmp_path_factory.mktemp("identify")
    srv = Server(
        write_config(
            folder,
            sim={"seed": SEED, "fault_endpoint": True},
            server={"data_dir": "data", "console": {"enabled": False}},
        )
    )
    try:
        yield srv
    finally:
        srv.stop()


def truth_of(config: Path) -> PlantTruth:
    _, scenario, _ = build(config)
    return SimHal.from_seed(scenario.plant, scenario.sample_period_s, SEED).truth


def enabled(srv: Server) -> None:
    state = srv.state()["state"]
    if state in ("fault", "estop"):
        assert srv.post("/api/reset").status_code == 200
    srv.post("/api/disable")
    assert srv.post("/api/enable").status_code == 200
    srv.wait_for(lambda: srv.state()["state"] == "enabled", what="enabled")


def identified_files(srv: Server) -> list[Path]:
    return sorted(srv.config.parent.glob("*.identified-*.yaml"))


def estimates(srv: Server) -> dict[str, Any]:
    gains = srv.get("/api/gains", params={"controller": "arc"}).json()["gains"]
    return {k: gains[k] for k in ("theta0", "theta_min", "theta_max")}


@pytest.fixture(scope="module")
def identified(server: Server) -> dict[str, Any]:
    """One whole identification, default request, answered when done."""
    enabled(server)
    response = server.post("/api/identify", {}, timeout=120)
    assert response.status_code == 200, response.text
    result: dict[str, Any] = response.json()
    return result


# --- refusals: nothing is queued, nothing moves --------------------------------------------------


def test_identify_is_refused_while_disabled(server: Server) -> None:
    server.post("/api/disable")
    server.wait_for(lambda: server.state()["state"] == "disabled", what="disabled")
    r = server.post("/api/identify", {})
    assert r.status_code == 409
    assert "disabled" in r.json()["detail"] and "enabled" in r.json()["detail"]
    assert server.state()["queue"] == []


def test_identify_is_refused_while_moving(server: Server) -> None:
    enabled(server)
    move = server.post("/api/moves", {"targets_mm": [20.0, 20.0, 20.0], "duration_s": 2.0}).json()
    server.wait_for(lambda: server.state()["state"] == "moving", what="moving")
    r = server.post("/api/identify", {})
    assert r.status_code == 409
    assert "moving" in r.json()["detail"]
    assert server.state()["queue"] == []
    server.wait_for(lambda: server.get(f"/api/moves/{move['id']}").json()["state"] == "done", 10, "move done")


def test_identify_is_refused_while_faulted(server: Server) -> None:
    enabled(server)
    assert server.post("/api/sim/faults", {"kind": "drive_fault", "axis": 1}).status_code == 200
    server.wait_for(lambda: server.state()["state"] == "fault", what="fault")
    r = server.post("/api/identify", {})
    assert r.status_code == 409
    assert "fault" in r.json()["detail"]
    assert server.post("/api/reset").status_code == 200


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ('{"n_strokes": 3}', "n_strokes: 3: Input should be a multiple of 2"),
        ('{"n_strokes": 40}', "n_strokes: 40: Input should be less than or equal to 12"),
        ('{"command_fraction": NaN}', "command_fraction: nan: Input should be a finite number"),
        ('{"command_fraction": 2.0}', "command_fraction: 2.0: Input should be less than or equal to 0.9"),
        ('{"apply": "maybe"}', "apply: 'maybe': Input should be a valid boolean"),
        ('{"speed": 10}', "speed: 10: Extra inputs are not permitted"),
    ],
)
def test_bad_identify_bodies_name_the_field(server: Server, raw: str, message: str) -> None:
    enabled(server)
    r = server.http.post("/api/identify", content=raw, headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert message in r.json()["detail"]
    assert server.state()["queue"] == [] and server.state()["state"] == "enabled"
    assert server.post("/api/identify", {}, params={"wait": "maybe"}).status_code == 422


def test_identify_needs_the_token(server: Server) -> None:
    enabled(server)
    assert server.post("/api/identify", {}, auth=False).status_code == 401
    assert server.state()["state"] == "enabled" and server.state()["queue"] == []


# --- an e-stop aborts and applies nothing --------------------------------------------------------


def test_an_estop_during_identification_aborts_it_and_applies_nothing(server: Server) -> None:
    enabled(server)
    before = estimates(server)
    files = identified_files(server)
    started = server.post("/api/identify", {"apply": True}, params={"wait": "false"})
    assert started.status_code == 202, started.text
    session = started.json()["id"]
    server.wait_for(lambda: server.get(f"/api/identify/{session}").json()["state"] == "exciting", 20, "exciting")
    server.wait_for(lambda: server.get(f"/api/identify/{session}").json()["progress"] > 0.05, 10, "progress")
    assert server.post("/api/estop").status_code == 200
    server.wait_for(lambda: server.get(f"/api/identify/{session}").json()["state"] == "aborted", 10, "aborted")
    state = server.get(f"/api/identify/{session}").json()
    assert "e-stop" in state["message"] and "nothing was applied" in state["message"]
    assert state["result"] is None and state["applied"] is None
    assert server.state()["state"] == "estop"
    assert estimates(server) == before
    assert identified_files(server) == files
    run = server.get(f"/api/runs/{session}").json()
    assert run["kind"] == "identify" and run["state"] == "aborted"
    # Nothing resumes: after the reset the machine is disabled and has nothing queued.
    assert server.post("/api/reset").status_code == 200
    assert server.state()["state"] == "disabled" and server.state()["queue"] == []


def test_a_stop_during_positioning_aborts_too(server: Server) -> None:
    enabled(server)
    # Stand somewhere else so that the identification starts with a move to its start.
    move = server.post("/api/moves", {"targets_mm": [60.0, 60.0, 60.0], "duration_s": 1.5}).json()
    server.wait_for(lambda: server.get(f"/api/moves/{move['id']}").json()["state"] == "done", 10, "move done")
    started = server.post("/api/identify", {}, params={"wait": "false"}).json()
    assert started["position_move"] is not None
    assert server.post("/api/moves", {"targets_mm": [1.0, 1.0, 1.0], "duration_s": 1.0}).status_code == 409
    assert server.post("/api/stop").status_code == 200
    server.wait_for(lambda: server.get(f"/api/identify/{started['id']}").json()["state"] == "aborted", 10, "aborted")
    assert server.get(f"/api/runs/{started['id']}").json()["state"] == "aborted"


# --- the whole identification against the truth --------------------------------------------------


def test_identified_values_match_the_truth(server: Server, identified: dict[str, Any]) -> None:
    truth = truth_of(server.config)
    assert identified["state"] == "done"
    axes = identified["result"]["axes"]
    for a, fit in enumerate(axes):
        th1, th2, fc = truth.theta1_v_s2_mm[0, a], truth.theta2_v_s_mm[0, a], truth.coulomb_v[0, a]
        assert abs(fit["theta1_v_s2_mm"] / th1 - 1) < 0.05, (a, fit["theta1_v_s2_mm"], th1)
        assert abs(fit["theta2_v_s_mm"] / th2 - 1) < 0.05, (a, fit["theta2_v_s_mm"], th2)
        assert abs(fit["coulomb_positive_v"] - fc) < 0.05, (a, fit["coulomb_positive_v"], fc)
        assert abs(fit["coulomb_negative_v"] - fc) < 0.05, (a, fit["coulomb_negative_v"], fc)
        assert fit["box_min"][0] < th1 < fit["box_max"][0]
        assert fit["box_min"][1] < th2 < fit["box_max"][1]
        assert fit["nrmse"] < 0.1


def test_the_identify_run_holds_the_fitted_trace_and_the_result(
    server: Server, identified: dict[str, Any], tmp_path: Path, root: Path
) -> None:
    run = server.get(f"/api/runs/{identified['run_id']}").json()
    assert run["kind"] == "identify" and run["state"] == "done"
    assert run["metrics"]["axes"] == identified["result"]["axes"]
    assert run["columns"][0] == "t_s" and "measured_mm_2" in run["columns"] and "command_v_0" in run["columns"]
    duration = identified["excitation"]["duration_s"]
    assert run["n_samples"] * 1e-3 >= duration
    csv = server.get(f"/api/runs/{identified['run_id']}/trace.csv").text
    assert len(csv.splitlines()) == run["n_samples"] + 1
    # The stored samples are what was fitted: the command line fits them to the same values.
    path = tmp_path / "identify.csv"
    path.write_text(csv)
    out = subprocess.run(
        [sys.executable, "-m", "server.cli", "identify", "--trace", str(path), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=root,
    )
    assert out.returncode == 0, out.stderr
    offline = json.loads(out.stdout)["axes"]
    for live, again in zip(identified["result"]["axes"], offline, strict=True):
        for key in ("theta1_v_s2_mm", "theta2_v_s_mm", "coulomb_positive_v", "coulomb_negative_v"):
            assert again[key] == pytest.approx(live[key], rel=1e-9), key
    events = server.get("/api/events", params={"kind": "identify"}).json()
    assert any(e["run_id"] == identified["run_id"] and "done" in e["message"] for e in events)


def test_the_excitation_stayed_inside_the_soft_limits(server: Server, identified: dict[str, Any]) -> None:
    low, high = identified["excitation"]["extent_mm"]
    assert min(low) >= -5.0 and max(high) <= 105.0
    move = server.get(f"/api/moves/{identified['excitation_move']}").json()
    assert move["state"] == "done"
    assert move["metrics"]["max_tracking_error_mm"] < 0.5


def test_apply_sets_the_estimates_and_writes_a_new_config(server: Server, identified: dict[str, Any]) -> None:
    original = server.config.read_text()
    enabled(server)
    r = server.post(f"/api/identify/{identified['run_id']}/apply")
    assert r.status_code == 200, r.text
    applied = r.json()
    path = Path(applied["config_path"])
    assert path.parent == server.config.parent and path != server.config
    assert server.config.read_text() == original  # never over the old file
    for kind in ("ac", "arc"):
        gains = server.get("/api/gains", params={"controller": kind}).json()["gains"]
        assert gains["theta0"] == applied["theta0"] and gains["theta_max"] == applied["theta_max"]
    data = yaml.safe_load(path.read_text())
    est = data["controllers"]["estimates"]
    assert est["theta1_v_s2_mm"]["initial"] == [row[0] for row in applied["theta0"]]
    assert est["theta2_v_s_mm"]["max"] == [row[1] for row in applied["theta_max"]]
    # Applying again writes a second file rather than touching the first.
    text = path.read_text()
    again = server.post(f"/api/identify/{identified['run_id']}/apply").json()
    assert Path(again["config_path"]) != path and path.read_text() == text
    audit = server.get("/api/events", params={"kind": "write", "limit": 10000}).json()
    assert any(e["message"] == f"apply identification {identified['run_id']}" for e in audit)


def test_apply_refuses_what_is_not_a_done_identification(server: Server, identified: dict[str, Any]) -> None:
    move_run = server.get("/api/runs", params={"kind": "move"}).json()[0]["id"]
    before = estimates(server)
    files = identified_files(server)
    r = server.post(f"/api/identify/{move_run}/apply")
    assert r.status_code == 409 and "identify" in r.json()["detail"]
    assert server.post("/api/identify/999999/apply").status_code == 404
    enabled(server)
    move = server.post("/api/moves", {"targets_mm": [10.0, 10.0, 10.0], "duration_s": 1.5}).json()
    server.wait_for(lambda: server.state()["state"] == "moving", what="moving")
    r = server.post(f"/api/identify/{identified['run_id']}/apply")
    assert r.status_code == 409 and "standstill" in r.json()["detail"]
    assert estimates(server) == before and identified_files(server) == files
    server.wait_for(lambda: server.get(f"/api/moves/{move['id']}").json()["state"] == "done", 10, "move done")


def test_arc_from_the_identified_values_meets_the_100_trial_goal(server: Server, identified: dict[str, Any]) -> None:
    """The core's goal (max tracking ≤ 0.06 mm, sync ≤ 0.03 mm, estimates in their boxes) for
    100 trials on the identified plant, ARC built from the config file the apply wrote.  The
    trials differ in where within an encoder count each axis starts, which changes every
    quantised reading the controller sees."""
    enabled(server)
    applied = server.post(f"/api/identify/{identified['run_id']}/apply").json()
    result = arc_on_plant(applied["config_path"], truth_of(server.config), N_TRIALS, SEED)
    summary = result.metrics.summary()
    assert summary["max_tracking_error_mm"] <= 0.06, summary
    assert summary["max_sync_error_mm"] <= 0.03, summary
    assert summary["estimates_in_bounds"] is True
    assert result.success
