"""The whole console on configs/canopen-virtual.yaml: the real server, its loop process, the CANopen
master and three emulated CiA 402 drives on the virtual bus inside it; nothing mocked."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from tests.paths import CANOPEN_VIRTUAL
from tests.service_harness import Server

MOVE = {"targets_mm": [30.0, 30.0, 30.0], "profile": "cycloidal", "duration_s": 1.0}
HEARTBEAT_S = 0.05
HOST_TIMING_TRIPS = ("node_lost", "loop_stalled", "tpdo_timeout")
"""Trips a stall of this shared host alone can cause (the bus is virtual, the drives emulated)."""


def canopen_config(folder: Path, **canopen: Any) -> Path:
    """configs/canopen-virtual.yaml in ``folder`` (its own database), ``hal.canopen`` keys updated."""
    data = yaml.safe_load(CANOPEN_VIRTUAL.read_text())
    data["server"]["data_dir"] = "data"
    data["server"]["console"]["enabled"] = False  # REST only: the console has tests of its own
    section = data["hal"]["canopen"]
    for key, value in canopen.items():
        if isinstance(value, dict):
            section.setdefault(key, {}).update(value)
        else:
            section[key] = value
    path = folder / "config.yaml"
    path.write_text(yaml.safe_dump(data, allow_unicode=True))
    return path


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(canopen_config(tmp_path_factory.mktemp("canopen")))
    try:
        yield srv
    finally:
        srv.stop()


def test_starts_disabled_on_the_emulated_drives(server: Server) -> None:
    s = server.state()
    assert s["state"] == "disabled" and s["hal"] == "canopen"
    assert s["loop"]["rate_hz"] == 500.0
    bus = s["bus"]
    assert bus["cycles"] > 0 and bus["last_emcy"] is None
    assert all(0 <= age < 2 * HEARTBEAT_S for age in bus["heartbeat_age_s"])


def test_a_30_mm_move_reaches_its_targets(server: Server) -> None:
    server.enable()
    r = server.post("/api/moves", MOVE)
    assert r.status_code == 202, r.text
    move = server.wait_move(r.json()["id"])
    assert move["state"] == "done"
    assert np.allclose(server.state()["positions_mm"], 30.0, atol=0.05)
    metrics = move["metrics"]
    assert metrics["max_tracking_error_mm"] < 0.4 and metrics["max_sync_error_mm"] < 0.2
    bus = server.state()["bus"]
    assert bus["late_tpdo_cycles"] <= 0.01 * bus["cycles"]


def test_identification_through_the_drives_finds_their_plant(server: Server) -> None:
    """New hardware, as the identification is for: the fit (told the drives' one-period command
    delay) recovers the emulated drives' plant, the sim HAL's draw of the same seed."""
    from server.config import load_config
    from server.config.building import plant_params
    from server.hal.sim import SimHal

    server.enable()
    r = server.post("/api/identify", {}, timeout=120)
    if r.status_code == 409 and any(f"(trip: {code})" in r.text for code in HOST_TIMING_TRIPS):
        # The 18 s excitation runs on a shared VM whose bare 1 ms loop stalls for tens of ms now and
        # then; the master then rightly trips (a heartbeat 2 periods old, a period over 100 ms).
        # That is the safety envelope working, not what this test is about: one more try, from reset.
        first = r.json()["detail"]
        server.post("/api/reset")
        server.enable()
        r = server.post("/api/identify", {}, timeout=120)
        assert r.status_code == 200, f"second try: {r.text} (first: {first})"
    assert r.status_code == 200, r.text
    cfg = load_config(server.config)
    truth = SimHal.from_seed(plant_params(cfg), cfg.sample_period_s, cfg.sim.seed, trial=cfg.sim.trial).truth
    for a, fit in enumerate(r.json()["result"]["axes"]):
        assert abs(fit["theta1_v_s2_mm"] / truth.theta1_v_s2_mm[0, a] - 1) < 0.05
        assert abs(fit["theta2_v_s_mm"] / truth.theta2_v_s_mm[0, a] - 1) < 0.05
        assert abs(fit["coulomb_positive_v"] - truth.coulomb_v[0, a]) < 0.05
        assert abs(fit["coulomb_negative_v"] - truth.coulomb_v[0, a]) < 0.05


def test_a_drive_fault_mid_move_stops_every_axis_and_logs_the_emcy(server: Server) -> None:
    server.enable()
    here = server.state()["positions_mm"][1]  # 30 mm from wherever an earlier test left the axes
    target = here - 30.0 if here > 35.0 else here + 30.0
    r = server.post("/api/moves", {**MOVE, "targets_mm": [target] * 3})
    assert r.status_code == 202, r.text
    server.wait_for(
        lambda: server.state()["state"] == "moving" and abs(server.state()["velocity_mm_s"][1]) > 20, what="moving fast"
    )
    r = server.post("/api/sim/faults", {"kind": "drive_fault", "axis": 1, "emcy_code": 0x2310})
    assert r.status_code == 200, r.text
    injected_tick = r.json()["tick"]
    server.wait_for(lambda: server.state()["state"] == "fault", what="fault")
    s = server.state()
    fault = s["fault"]
    assert fault["code"] == "drive_fault" and fault["axis"] == 1
    assert "EMCY 0x2310 (continuous over-current)" in fault["message"] and "node 2" in fault["message"]
    assert fault["tick"] - injected_tick <= 1  # the SYNC after the injection
    assert s["command_v"] == [0.0, 0.0, 0.0]
    assert "0x2310" in s["bus"]["last_emcy"]

    def logged() -> bool:  # the recorder writes the loop's events to the log every 100 ms
        events = server.get("/api/events", params={"limit": 10000}).json()
        return any("EMCY 0x2310 (continuous over-current)" in str(e) for e in events)

    server.wait_for(logged, 2.0, "the EMCY in the event log")
    # Every axis stopped: no torque, so friction brings them to rest (τ = θ1/θ2 ≈ 0.05 s) and they stay.
    server.wait_for(lambda: server.state()["tick"] > s["tick"] + 250, what="0.5 s of coasting")
    resting = server.state()
    server.wait_for(lambda: server.state()["tick"] > resting["tick"] + 300, what="0.6 s more")
    assert np.allclose(server.state()["positions_mm"], resting["positions_mm"], atol=0.02)
    assert server.post("/api/enable").status_code == 409  # a fault latches until reset
    r = server.post("/api/reset")
    assert r.status_code == 200, r.text
    assert server.state()["state"] == "disabled" and server.state()["bus"]["last_emcy"] is None
    server.enable()


def test_node_loss_is_a_fault_within_three_heartbeat_periods(server: Server) -> None:
    """Runs last in this module: a lost node does not come back, so the server stays faulted."""
    server.enable()
    r = server.post("/api/sim/faults", {"kind": "heartbeat_loss", "axis": 0})
    assert r.status_code == 200, r.text
    injected_tick = r.json()["tick"]
    server.wait_for(lambda: server.state()["state"] == "fault", what="fault")
    s = server.state()
    fault = s["fault"]
    assert fault["code"] == "node_lost" and fault["axis"] == 0 and "no heartbeat" in fault["message"]
    assert (fault["tick"] - injected_tick) * 0.002 <= 3 * HEARTBEAT_S
    assert s["command_v"] == [0.0, 0.0, 0.0]
    r = server.post("/api/reset")
    assert r.status_code == 409 and "heartbeat" in r.json()["detail"]
    assert server.state()["state"] == "fault"


def test_a_master_that_goes_silent_mid_move_finds_its_drives_quick_stopped(tmp_path: Path) -> None:
    """hal.canopen.emulator.master_silence: 0.3 s after the enable the loop's read blocks for 0.5 s
    (no SYNC, RPDO or heartbeat: a hung master).  The drives quick-stop on their own after the
    consumer time; when the master resumes it faults with drive_quick_stop and the drives' EMCY."""
    config = canopen_config(tmp_path, emulator={"master_silence": {"after_enable_s": 0.3, "silent_s": 0.5}})
    srv = Server(config)
    try:
        srv.enable()
        r = srv.post("/api/moves", MOVE)
        assert r.status_code == 202, r.text
        move_id = r.json()["id"]
        # While the master hangs the API sees the loop's heartbeat stop (loop_stalled); once it
        # resumes, the loop reports what the drives did meanwhile.
        seen: set[str] = set()

        def faulted_by_the_drives() -> bool:
            fault = srv.state()["fault"] or {}
            seen.add(str(fault.get("code")))
            return fault.get("code") == "drive_quick_stop"

        srv.wait_for(faulted_by_the_drives, 5.0, "the fault after the silence")
        assert "loop_stalled" in seen, seen
        s = srv.state()
        fault = s["fault"]
        assert fault["code"] == "drive_quick_stop", fault
        # The heartbeat's EMCY, or the SYNC's if the heartbeat thread beat once after the last SYNC.
        emcy = (
            "EMCY 0x8130 (life guard or heartbeat error)"
            if "0x8130" in fault["message"]
            else "EMCY 0x8100 (communication)"
        )
        assert emcy in fault["message"] and emcy in s["bus"]["last_emcy"]
        assert "lost this master" in fault["message"] and "this master had sent no SYNC for" in fault["message"]
        assert s["command_v"] == [0.0, 0.0, 0.0]
        # Stopped mid-move, by the drives, not at the target; and at rest from there on.  The silence
        # counts from the enable, the move from its POST: on a loaded host the move may have run
        # only ~0.1 s (0.2 mm of the cycloid) when the master hangs, so "moved" is a few counts.
        assert all(0.05 < x < 29.0 for x in s["positions_mm"]), s["positions_mm"]
        assert srv.wait_move(move_id)["state"] in ("aborted", "failed")
        resting = srv.state()
        srv.wait_for(lambda: srv.state()["tick"] > resting["tick"] + 150, what="0.3 s more")
        assert np.allclose(srv.state()["positions_mm"], resting["positions_mm"], atol=0.02)
        # A drive that stopped for a lost master is not in fault: a reset clears the master's fault.
        r = srv.post("/api/reset")
        assert r.status_code == 200, r.text
        assert srv.state()["state"] == "disabled" and srv.state()["bus"]["last_emcy"] is None
        # Not enabled again here: each axis ran on its held torque for the consumer time, then down
        # its own ramp, so they stop millimetres apart, beyond the machine's synchronisation trip.
    finally:
        srv.stop()


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"bitrate_bit_s": 500_000}, "hal.canopen: bus load 97.8 % exceeds 70 %: 10 frames and 806 bits per cycle"),
        ({"eds_file": "missing.eds"}, "hal.canopen.eds_file: 'missing.eds'"),
        ({"emulator": {"node_ids": [1, 2, 5]}, "node_ids": [1, 2, 3]}, "axis 2 (node 3): does not answer"),
        (
            {"emulator": {"refuse_mode_axes": [2]}},
            "axis 2 (node 3): 0x6061:0 (modes of operation display) reads back 0",
        ),
    ],
)
def test_a_refused_start_up_says_why(tmp_path: Path, changes: dict[str, Any], message: str) -> None:
    with pytest.raises(RuntimeError) as info:
        srv = Server(canopen_config(tmp_path, **changes))
        srv.stop()
    assert message in str(info.value)
