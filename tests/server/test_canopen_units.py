"""The CANopen pieces that need no bus: bus-load arithmetic, the CiA 402 tables, the config's
validation, and the machine's compensation of a one-period command lag."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from arcsync_core.errors import ConfigError
from server.config import parse_config
from server.config.building import build
from server.hal.canopen import cia402
from server.hal.canopen.busload import cyclic_load, frame_bits
from server.hal.canopen.cia402 import DriveState
from server.hal.canopen.settings import canopen_settings
from server.hal.sim import SimHal
from server.machine.commands import Enable, QueueMove
from server.machine.machine import Machine
from server.machine.moves import MoveRequest
from server.machine.safety import safety_limits
from tests.paths import CANOPEN_VIRTUAL

VIRTUAL = CANOPEN_VIRTUAL


# ---- bus load ---------------------------------------------------------------------------------


def test_frame_bits_follow_the_can_formula() -> None:
    assert [frame_bits(n, worst_case=False) for n in (0, 4, 8)] == [47, 79, 111]
    assert [frame_bits(n) for n in (0, 4, 8)] == [47 + 8, 79 + 16, 111 + 24]


@pytest.mark.parametrize(
    ("frames", "nominal", "worst", "rate_hz"),
    [
        # SYNC + 3 RPDO (4 B) + 6 TPDO: the table says 6 B each, but its bit counts are those of
        # three 6-byte and three 7-byte TPDOs (3 × 6 B would give 854 / 1030).
        ([0] + [4] * 3 + [6] * 3 + [7] * 3, 878, 1060, 660),
        ([0] + [4] * 3 + [8] * 3, 617, 745, 940),  # SYNC + 3 RPDO (4 B) + 3 TPDO (8 B)
    ],
)
def test_bus_load_matches_the_prototypes_table(frames: list[int], nominal: int, worst: int, rate_hz: int) -> None:
    load = cyclic_load(frames, 500.0, 1_000_000, 3, math.inf)
    assert (load.frames_per_cycle, load.bits_per_cycle_nominal, load.bits_per_cycle_worst) == (
        len(frames),
        nominal,
        worst,
    )
    assert round(load.highest_rate_hz, -1) == rate_hz


# ---- CiA 402 ------------------------------------------------------------------------------------


def test_each_state_decodes_from_the_statusword_it_reports() -> None:
    for state, word in cia402.STATUSWORD_OF.items():
        assert cia402.decode_state(word) is state


@pytest.mark.parametrize(
    ("start", "target", "steps"),
    [
        (DriveState.SWITCH_ON_DISABLED, DriveState.OPERATION_ENABLED, 3),
        (DriveState.OPERATION_ENABLED, DriveState.SWITCHED_ON, 1),
        (DriveState.SWITCH_ON_DISABLED, DriveState.SWITCHED_ON, 2),
    ],
)
def test_the_master_steps_reach_the_target_through_the_drive_transitions(
    start: DriveState, target: DriveState, steps: int
) -> None:
    state, previous = start, 0
    for _ in range(steps):
        word = cia402.controlword_toward(state, target)
        state, previous = cia402.next_state(state, word, previous), word
    assert state is target


def test_fault_reset_needs_a_rising_edge() -> None:
    held = cia402.next_state(DriveState.FAULT, cia402.CW_FAULT_RESET, cia402.CW_FAULT_RESET)
    assert held is DriveState.FAULT
    assert cia402.next_state(DriveState.FAULT, cia402.CW_FAULT_RESET, 0) is DriveState.SWITCH_ON_DISABLED


def test_emcy_texts_take_the_most_specific_entry() -> None:
    assert cia402.emcy_text(0x2310) == "continuous over-current"
    assert cia402.emcy_text(0x2311) == "continuous over-current"  # a sub-code of 0x2310
    assert cia402.emcy_text(0x4321) == "temperature"
    assert cia402.describe_emcy(0x8611, 0x81) == "EMCY 0x8611 (following error), error register 0x81"


# ---- config -------------------------------------------------------------------------------------


def virtual(**canopen: Any) -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load(VIRTUAL.read_text())
    data["hal"]["canopen"].update(canopen)
    return data


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"node_ids": [1, 2, 0]}, "hal.canopen.node_ids[2]: 0: Input should be greater than or equal to 1"),
        ({"node_ids": [1, 2, 2]}, "node_ids: [1, 2, 2] must be three different node ids"),
        ({"bitrate_bit_s": 300_000}, "hal.canopen.bitrate_bit_s: 300000:"),
        ({"heartbeat_period_s": float("nan")}, "hal.canopen.heartbeat_period_s: nan: Input should be a finite number"),
        (
            {"heartbeat_period_s": 0.0005},
            "hal.canopen.heartbeat_period_s: 0.0005: Input should be greater than or equal",
        ),
        ({"heartbeat_period_s": 0.0505}, "heartbeat_period_s: 0.0505 must be a whole number of ms"),
        (
            {"tpdo_deadline_fraction": 1.0},
            "hal.canopen.tpdo_deadline_fraction: 1.0: Input should be less than or equal to 0.95",
        ),
        ({"units": {"counts_per_mm": float("inf")}}, "hal.canopen.units.counts_per_mm: inf: Input should be a finite"),
        (
            {"units": {"counts_per_mm": 65.19, "torque_per_mille_per_v": 4000}},
            "hal.canopen.units.torque_per_mille_per_v: 4000: Input should be less than or equal to 3276.7",
        ),
        ({"interface": "socketcan"}, "emulate: true needs interface 'virtual'"),
        ({"consumer_heartbeat_ms": 30}, "consumer_heartbeat_ms: 30 must be at least 2 × master_heartbeat_ms = 40 ms"),
        (
            {"consumer_heartbeat_ms": float("nan")},
            "hal.canopen.consumer_heartbeat_ms: nan: Input should be a finite number",
        ),
        (
            {"consumer_heartbeat_ms": 70000},
            "hal.canopen.consumer_heartbeat_ms: 70000: Input should be less than or equal to 30000",
        ),
        ({"master_heartbeat_ms": 2}, "hal.canopen.master_heartbeat_ms: 2: Input should be greater than or equal to 5"),
        ({"master_heartbeat_ms": 20.5}, "hal.canopen.master_heartbeat_ms: 20.5: Input should be a valid integer"),
        ({"master_node_id": 2}, "master_node_id: 2 must differ from the drives' node_ids [1, 2, 3]"),
        ({"master_node_id": 128}, "hal.canopen.master_node_id: 128: Input should be less than or equal to 127"),
        (
            {"quick_stop_deceleration_mm_s2": float("inf")},
            "hal.canopen.quick_stop_deceleration_mm_s2: inf: Input should be a finite number",
        ),
        (
            {"quick_stop_deceleration_mm_s2": 0},
            "hal.canopen.quick_stop_deceleration_mm_s2: 0: Input should be greater than 0",
        ),
        ({"max_consecutive_late": 3}, "max_consecutive_late: 3: renamed late_tpdo_cycles_to_fault"),
        (
            {"emulate": False, "interface": "socketcan", "emulator": {"master_silence": {"silent_s": 0.2}}},
            "emulator.master_silence: needs emulate: true",
        ),
        (
            {"emulator": {"master_silence": {"silent_s": -1}}},
            "hal.canopen.emulator.master_silence.silent_s: -1: Input should be greater than 0",
        ),
        (
            {"late_tpdo_cycles_to_fault": 0},
            "hal.canopen.late_tpdo_cycles_to_fault: 0: Input should be greater than or equal to 1",
        ),
    ],
)
def test_bad_canopen_fields_name_field_value_and_bound(changes: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(virtual(**changes), "x.yaml")
    assert message in str(info.value)


def test_the_consumer_time_must_span_ten_sample_periods() -> None:
    data = virtual(consumer_heartbeat_ms=50, master_heartbeat_ms=20)
    data["sample_period_s"] = 0.01
    with pytest.raises(
        ConfigError,
        match=r"hal\.canopen\.consumer_heartbeat_ms: 50 must be at least 10 sample "
        r"periods = 100 ms",
    ):
        canopen_settings(parse_config(data), VIRTUAL)


def test_the_lost_master_settings_reach_the_hal() -> None:
    s = canopen_settings(parse_config(virtual()), VIRTUAL)
    assert (s.master_node_id, s.master_heartbeat_s, s.consumer_heartbeat_s) == (127, 0.02, 0.1)
    assert s.quick_stop_deceleration_mm_s2 == 1000.0 and s.late_tpdo_cycles_to_fault == 10
    assert s.silence_after_enable_s is None


def test_a_canopen_hal_needs_its_section() -> None:
    data = virtual()
    del data["hal"]["canopen"]
    with pytest.raises(ConfigError, match=r"kind canopen needs a hal\.canopen section"):
        parse_config(data, "x.yaml")


def test_start_up_checks_that_need_more_than_the_file() -> None:
    with pytest.raises(ConfigError, match=r"bus load 97\.8 % exceeds 70 %"):
        canopen_settings(parse_config(virtual(bitrate_bit_s=500_000)), VIRTUAL)
    with pytest.raises(ConfigError, match=r"hal\.canopen\.eds_file: 'nowhere\.eds'"):
        canopen_settings(parse_config(virtual(eds_file="nowhere.eds")), VIRTUAL)
    with pytest.raises(ConfigError, match=r"counts_per_mm: 60\.0 must be 1/0\.0153398"):
        canopen_settings(parse_config(virtual(units={"counts_per_mm": 60.0, "torque_per_mille_per_v": 200})), VIRTUAL)
    settings = canopen_settings(parse_config(virtual()), VIRTUAL)
    assert settings.eds_path.name == "arcsync-cia402.eds" and settings.bus_load().load == pytest.approx(0.489, abs=1e-3)


def test_the_example_config_is_valid_apart_from_its_eds(configs_dir: Path) -> None:
    path = configs_dir / "canopen-example.yaml"
    cfg = parse_config(yaml.safe_load(path.read_text()), str(path))
    assert cfg.hal.kind == "canopen" and cfg.hal.canopen is not None and not cfg.hal.canopen.emulate
    with pytest.raises(ConfigError, match=r"my-drive\.eds"):  # the template names a file you supply
        canopen_settings(cfg, path)


# ---- the machine's lag compensation ----------------------------------------------------------


def reference_move(hal: Any, compensate: bool) -> dict[str, float]:
    cfg, scenario, controllers = build(VIRTUAL)
    machine = Machine(hal, controllers, "arc", scenario.estimator, safety_limits(cfg), scenario.sample_period_s)
    if not compensate:
        machine.command_lag_s = 0.0
    machine.cycle()
    machine.handle(Enable())
    machine.handle(QueueMove(MoveRequest(1, (30.0, 30.0, 30.0), duration_s=1.0)))
    for _ in range(int(1.8 / scenario.sample_period_s)):
        machine.cycle()
    done = [e for e in machine.events if e.get("type") == "move" and e.get("metrics")]
    assert done, machine.events
    metrics: dict[str, float] = done[-1]["metrics"]
    return metrics


def test_the_predictor_makes_a_lagging_drive_track_like_the_sim_hal() -> None:
    cfg, scenario, _ = build(VIRTUAL)
    sim = SimHal.from_seed(scenario.plant, scenario.sample_period_s, cfg.sim.seed)
    lagging = SimHal.from_seed(scenario.plant, scenario.sample_period_s, cfg.sim.seed, command_lag_cycles=1)
    compensated = SimHal.from_seed(scenario.plant, scenario.sample_period_s, cfg.sim.seed, command_lag_cycles=1)
    ideal = reference_move(sim, compensate=False)
    raw = reference_move(lagging, compensate=False)
    fixed = reference_move(compensated, compensate=True)
    assert fixed["max_tracking_error_mm"] <= 1.3 * ideal["max_tracking_error_mm"]
    assert raw["max_tracking_error_mm"] > 1.5 * fixed["max_tracking_error_mm"]


# ---- the benchmark's configs ------------------------------------------------------------------


@pytest.mark.parametrize(("rate_hz", "hal"), [(500.0, "canopen"), (250.0, "sim")])
def test_bench_configs_change_only_rate_tuning_and_hal(tmp_path: Path, rate_hz: float, hal: str) -> None:
    from server.bench.canopen import RATE_TUNING, bench_config

    path = bench_config(VIRTUAL, tmp_path, rate_hz, hal)
    cfg, scenario, _ = build(path)
    assert cfg.hal.kind == hal and scenario.sample_period_s == pytest.approx(1.0 / rate_hz)
    assert not cfg.server.console.enabled
    base = parse_config(yaml.safe_load(VIRTUAL.read_text()))
    expected_bw = RATE_TUNING.get(rate_hz, {}).get(
        "velocity_estimator.bandwidth_hz", base.velocity_estimator.bandwidth_hz
    )
    assert cfg.velocity_estimator.bandwidth_hz == expected_bw
    assert cfg.plant == base.plant and cfg.trajectory == base.trajectory and cfg.sim == base.sim


# ---- bench canopen ------------------------------------------------------------------------------


def test_the_bench_fails_its_late_tpdo_verdict_when_the_counters_are_missing() -> None:
    from server.bench.canopen import late_tpdo_verdict

    assert late_tpdo_verdict({"moves": 3}, 500.0) == (False, pytest.approx(float("nan"), nan_ok=True), False)
    assert late_tpdo_verdict({"cycles": 0, "late_tpdo_cycles": 0}, 500.0)[::2] == (False, False)
    assert late_tpdo_verdict({"cycles": 10_000, "late_tpdo_cycles": 10}, 500.0) == (True, 0.001, True)
    assert late_tpdo_verdict({"cycles": 10_000, "late_tpdo_cycles": 11}, 500.0)[2] is False
    assert late_tpdo_verdict({"cycles": 10_000, "late_tpdo_cycles": 1}, 250.0)[2] is False


def test_the_bench_measures_the_hosts_own_bare_loop() -> None:
    from server.bench.canopen import host_latency

    host = host_latency(0.002, 0.5)
    assert host["periods"] >= 200 and host["period_s"] == 0.002
    # Timing of an empty loop: the median period is on target to well under a period, whatever the host.
    assert 0 <= host["p50_jitter_us"] <= host["p99_jitter_us"] <= host["max_jitter_us"]
    assert host["p50_jitter_us"] < 1000 and 0.0 <= host["late_share"] < 0.5
