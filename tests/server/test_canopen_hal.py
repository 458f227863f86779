"""The CANopen HAL against emulated CiA 402 drives: both sides the real canopen stack on python-can's
virtual bus (a channel of its own per test), nothing mocked.

Timing claims (fault within one cycle, node loss within 3 heartbeat periods) are measured in SYNC
cycles and wall-clock seconds of the real exchange.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.config.building import build
from server.hal.base import HalFault, HalState
from server.hal.canopen.cia402 import DriveState
from server.hal.canopen.drive_emulator import DriveEmulator, DriveUnits, SyncRecord
from server.hal.canopen.faults import late_tpdo_fault
from server.hal.canopen.hal import CanopenSettings, CanopenStartupError, EmulatedCanopenHal
from server.hal.canopen.settings import DEFAULT_EDS
from tests.paths import CANOPEN_VIRTUAL

pytestmark = pytest.mark.usefixtures("quiet_collector")  # this process is a bus master in real time

PERIOD_S = 0.002
HEARTBEAT_S = 0.05
_, SCENARIO, _ = build(CANOPEN_VIRTUAL)
PLANT = SCENARIO.plant
UNITS = DriveUnits(1.0 / PLANT.encoder_mm_per_count, 1000.0, 200.0)
CONSUMER_S = 1.0
"""The drives' consumer time here: this test process is no real-time master (normal priority on a
shared host), and a held-off thread must not look like a lost master in tests about other things.
The lost-master reaction has tests of its own (test_canopen_lost_master.py)."""


def make_hal(
    *,
    node_ids: tuple[int, int, int] = (1, 2, 3),
    drive_ids: tuple[int, int, int] = (1, 2, 3),
    bitrate: int = 1_000_000,
    eds: Path = DEFAULT_EDS,
    refuse_mode_axes: tuple[int, ...] = (),
    heartbeat_s: float = HEARTBEAT_S,
    late_tpdo_cycles_to_fault: int = 10,
    period_s: float = PERIOD_S,
) -> EmulatedCanopenHal:
    """A HAL and its emulated drives on a channel of their own (the product's tolerance of late cycles)."""
    channel = f"test-{uuid.uuid4().hex}"
    emulator = DriveEmulator(
        PLANT, period_s, drive_ids, DEFAULT_EDS, UNITS, channel=channel, refuse_mode_axes=refuse_mode_axes
    )
    settings = CanopenSettings(
        "virtual",
        channel,
        bitrate,
        node_ids,
        eds,
        UNITS,
        heartbeat_s,
        period_s,
        late_tpdo_cycles_to_fault=late_tpdo_cycles_to_fault,
        sdo_timeout_s=0.1,
        consumer_heartbeat_s=CONSUMER_S,
    )
    return EmulatedCanopenHal(settings, emulator)


@pytest.fixture
def hal() -> Iterator[EmulatedCanopenHal]:
    h = make_hal()
    h.start()
    try:
        yield h
    finally:
        h.close()


def cycle(hal: EmulatedCanopenHal, tick: int, command_v: float = 0.0) -> np.ndarray:
    """One loop period as the machine runs it: read, write, sleep out the period."""
    t0 = time.perf_counter()
    positions = hal.read(tick)
    hal.write(tick, np.full(3, command_v))
    time.sleep(max(0.0, hal.settings.sample_period_s - (time.perf_counter() - t0)))
    return positions


def emulated_states(hal: EmulatedCanopenHal) -> list[DriveState]:
    return [hal.emulator.drive_state(axis) for axis in range(3)]


def test_bring_up_enable_and_disable(hal: EmulatedCanopenHal) -> None:
    assert hal.state is HalState.DISABLED
    assert [hal.emulator.nmt_state(a) for a in range(3)] == ["OPERATIONAL"] * 3
    assert emulated_states(hal) == [DriveState.SWITCH_ON_DISABLED] * 3
    hal.enable()
    assert hal.state is HalState.ENABLED
    assert list(hal.drive_states) == emulated_states(hal) == [DriveState.OPERATION_ENABLED] * 3
    # 1 V for 0.2 s moves every axis forward; the master reads what the drives' encoders read.
    for tick in range(100):
        cycle(hal, tick, 1.0)
    measured = hal.read(100)
    hal.write(100, np.zeros(3))
    assert np.all(measured > 0.5)
    # Against the drives' own record of that SYNC: the plant does not wait for this thread.
    at_sync = wait_records(hal, lambda rs: rs and rs[-1].sync_at >= hal.last_sync_sent_at)[-1]
    assert np.allclose(measured, at_sync.position_mm, atol=0.1)
    hal.disable()
    assert list(hal.drive_states) == emulated_states(hal) == [DriveState.SWITCHED_ON] * 3
    assert hal.state is HalState.DISABLED


def test_the_command_acts_one_sync_later(hal: EmulatedCanopenHal) -> None:
    """A torque written after SYNC k is applied from SYNC k+1: the lag the machine compensates.

    Read from the drives' own per-SYNC records (bus time stamps), not from this thread's timing:
    on a busy host a read can return at its deadline before the drives have taken the SYNC, but
    what they latched at which SYNC does not depend on that."""
    assert hal.command_lag_cycles == 1
    hal.enable()
    for tick in range(5):
        cycle(hal, tick, 0.0)
    hal.read(5)
    sent_from = time.time()
    hal.write(5, np.full(3, 5.0))  # one RPDO per drive carrying 1000 ‰, after SYNC 5's exchange
    sent_by = time.time()
    for tick in range(6, 12):
        cycle(hal, tick, 0.0)  # zero again from the next exchange on
    records = wait_records(hal, lambda rs: any(r.sync_at > sent_by for r in rs[-4:]))
    applied = [r for r in records if r.torque_per_mille == (1000, 1000, 1000)]
    assert len(applied) == 1, applied  # latched at exactly one SYNC
    k = records.index(applied[0])
    before, at, after = records[k - 1], records[k], records[k + 1]
    for axis in range(3):
        # The RPDO came between SYNC k-1 and SYNC k (the first SYNC after it) ...
        assert sent_from <= at.rpdo_at[axis] <= sent_by
        assert before.sync_at < at.rpdo_at[axis] < at.sync_at
    assert before.torque_per_mille == (0, 0, 0)
    # ... and moved the plant only from SYNC k: at rest until then, moving by SYNC k+1.
    assert before.position_mm == at.position_mm == (0.0, 0.0, 0.0)
    assert all(x > 0.0 for x in after.position_mm)


def wait_records(hal: EmulatedCanopenHal, done: Any, timeout_s: float = 2.0) -> list[SyncRecord]:
    """The drives' SYNC records once ``done(records)`` holds (the drives may still be taking the last SYNC)."""
    end = time.monotonic() + timeout_s
    records = hal.emulator.sync_records()
    while not done(records) and time.monotonic() < end:
        time.sleep(0.005)
        records = hal.emulator.sync_records()
    return records


def test_drive_fault_is_a_fault_within_one_cycle_with_the_emcy_text(hal: EmulatedCanopenHal) -> None:
    hal.enable()
    for tick in range(20):
        cycle(hal, tick, 2.0)
    hal.inject("drive_fault", 1, emcy_code=0x2310)
    with pytest.raises(HalFault) as info:
        cycle(hal, 20, 2.0)  # the first SYNC after the fault
    fault = info.value
    assert fault.code == "drive_fault" and fault.axis == 1
    assert "EMCY 0x2310 (continuous over-current)" in fault.message and "node 2" in fault.message
    assert hal.state is HalState.FAULT and hal.last_emcy is not None
    hal.write(21, np.full(3, 2.0))  # ignored: the HAL is latched, every drive gets 0 ‰
    hal.disable()
    assert emulated_states(hal) == [DriveState.SWITCHED_ON, DriveState.FAULT, DriveState.SWITCHED_ON]
    with pytest.raises(HalFault):
        hal.enable()  # refused until reset
    hal.reset()
    assert hal.state is HalState.DISABLED and hal.last_emcy is None
    assert emulated_states(hal) == [DriveState.SWITCHED_ON] * 3
    hal.enable()
    assert emulated_states(hal) == [DriveState.OPERATION_ENABLED] * 3


def test_all_axes_get_zero_torque_after_a_fault(hal: EmulatedCanopenHal) -> None:
    hal.enable()
    for tick in range(20):
        cycle(hal, tick, 3.0)
    hal.inject("drive_fault", 0)
    with pytest.raises(HalFault):
        cycle(hal, 20, 3.0)
    hal.write(21, np.full(3, 3.0))
    hal.read(22)
    assert [d.torque_per_mille for d in hal.emulator.drives] == [0, 0, 0]


@pytest.mark.parametrize("kind", ["node_loss", "heartbeat_loss"])
def test_node_loss_is_a_fault_within_three_heartbeat_periods(hal: EmulatedCanopenHal, kind: str) -> None:
    hal.enable()
    for tick in range(10):
        cycle(hal, tick)
    hal.inject(kind, 2)
    t0 = time.monotonic()
    tick = 10
    with pytest.raises(HalFault) as info:
        while time.monotonic() - t0 < 10 * HEARTBEAT_S:
            cycle(hal, tick)
            tick += 1
    elapsed = time.monotonic() - t0
    assert elapsed <= 3 * HEARTBEAT_S, f"{kind}: fault after {elapsed:.3f} s"
    assert info.value.axis == 2
    # Node loss silences the TPDOs too, so the TPDO deadline may see it first; heartbeat loss only the watchdog.
    assert info.value.code in (("tpdo_timeout", "node_lost") if kind == "node_loss" else ("node_lost",))
    hal.disable()
    assert emulated_states(hal)[:2] == [DriveState.SWITCHED_ON] * 2
    with pytest.raises(HalFault, match="heartbeat"):
        hal.reset()  # a lost node does not come back by resetting
    assert hal.state is HalState.FAULT


def test_late_tpdos_are_counted_and_a_run_of_them_is_a_fault() -> None:
    # 10 ms periods: the emulator's late frames go out just past the deadline, and on a shared
    # machine its timer thread can be held off for a few hundred µs; at 2 ms that could push them
    # past the next SYNC, where no master can tell them from that cycle's.
    hal = make_hal(late_tpdo_cycles_to_fault=4, period_s=0.01)
    hal.start()
    try:
        _late_tpdos(hal)
    finally:
        hal.close()


def _late_tpdos(hal: EmulatedCanopenHal) -> None:
    hal.enable()
    for tick in range(5):
        cycle(hal, tick)
    late_before = hal.counters[1]
    hal.inject("late_tpdo", 0, cycles=2)  # two late cycles: tolerated (4 make the fault)
    for tick in range(5, 15):
        cycle(hal, tick)
    assert hal.counters[1] - late_before >= 2
    assert hal.state is HalState.ENABLED
    hal.inject("late_tpdo", 0, cycles=50)
    with pytest.raises(HalFault) as info:
        for tick in range(15, 30):
            cycle(hal, tick)
    assert info.value.code == "tpdo_timeout" and "4 cycles in a row" in info.value.message


def test_late_runs_are_counted_per_drive() -> None:
    # Five late cycles of drive 0, then five of drive 1: ten late cycles in a row on the bus, but
    # no drive missed more than five, so a threshold of eight is not reached.  The margins go both
    # ways on a loaded host: a stall can lengthen one run by a cycle or two (5 + 2 < 8), and this
    # normal-priority test master, starved, can count a late frame as on time (CI counted 5 of 6
    # with runs of 3 and a threshold of 6); ten late cycles still make eight with two missed.
    hal = make_hal(late_tpdo_cycles_to_fault=8, period_s=0.01)
    hal.start()
    try:
        hal.enable()
        for tick in range(5):
            cycle(hal, tick)
        late_before = hal.counters[1]
        hal.inject("late_tpdo", 0, cycles=5)
        for tick in range(5, 10):
            cycle(hal, tick)
        hal.inject("late_tpdo", 1, cycles=5)
        for tick in range(10, 24):
            cycle(hal, tick)
        assert hal.counters[1] - late_before >= 8  # what counting any drive's lateness would have faulted on
        assert hal.state is HalState.ENABLED
        assert 2 <= hal.counters[2] < 8  # one drive's run (a miscounted frame can split one)
    finally:
        hal.close()


def test_the_late_tpdo_fault_names_the_drive_with_the_longest_run() -> None:
    fault = late_tpdo_fault([1, 0, 10], 10, (1, 2, 3), 0.0018, 19)
    assert fault.axis == 2 and fault.code == "tpdo_timeout"
    assert fault.message == "axis 2 (node 3): no TPDO within 1.80 ms of SYNC for 10 cycles in a row at tick 19"
    both = late_tpdo_fault([11, 0, 12], 10, (1, 2, 3), 0.0018, 30)
    assert both.axis == 2 and both.message.startswith("axis 2 (node 3), axis 0 (node 1): ")
    assert "12 cycles in a row" in both.message


def test_a_bus_load_above_70_percent_is_refused_with_the_figures() -> None:
    h = make_hal(bitrate=500_000)
    with pytest.raises(CanopenStartupError) as info:
        h.start()
    message = str(info.value)
    assert "bus load 97.8 % exceeds 70 %" in message and "10 frames and 806 bits per cycle" in message
    assert "970 with worst-case stuffing" in message and "fits up to 357 Hz" in message
    assert emulated_states(h) == [DriveState.SWITCH_ON_DISABLED] * 3
    h.emulator.close()


def test_a_missing_eds_is_refused(tmp_path: Path) -> None:
    h = make_hal(eds=tmp_path / "nowhere.eds")
    with pytest.raises(CanopenStartupError, match=r"nowhere\.eds does not exist"):
        h.start()
    h.emulator.close()


def test_a_node_that_does_not_answer_is_refused() -> None:
    h = make_hal(node_ids=(1, 2, 9))
    with pytest.raises(CanopenStartupError, match=r"axis 2 \(node 9\): does not answer"):
        h.start()
    assert h.state is not HalState.ENABLED
    assert emulated_states(h) == [DriveState.SWITCH_ON_DISABLED] * 3
    h.emulator.close()


def test_a_mode_that_does_not_read_back_is_refused() -> None:
    h = make_hal(refuse_mode_axes=(1,))
    with pytest.raises(CanopenStartupError) as info:
        h.start()
    assert "axis 1 (node 2): 0x6061:0 (modes of operation display) reads back 0, expected 10" in str(info.value)
    assert emulated_states(h) == [DriveState.SWITCH_ON_DISABLED] * 3
    # The node is left PRE-OPERATIONAL: no PDO traffic from a drive that refused its configuration.
    assert [h.emulator.nmt_state(a) for a in range(3)] == ["PRE-OPERATIONAL"] * 3
    h.emulator.close()


def test_the_pdo_mapping_is_what_the_master_wrote(hal: EmulatedCanopenHal) -> None:
    """The emulator takes its PDO layout from its object dictionary, as the master wrote it over SDO."""
    drive = hal.emulator.drives[0]
    assert [(p.cob_id, p.objects) for p in drive.tpdos] == [(0x181, (0x6064, 0x606C)), (0x281, (0x6041,))]
    assert [(p.cob_id, p.objects) for p in drive.rpdos] == [(0x201, (0x6040, 0x6071))]
