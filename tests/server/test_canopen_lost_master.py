"""Drives that watch their master: the CANopen HAL and three emulated drives on python-can's
virtual bus, both sides the real canopen stack, nothing mocked.

The master is made silent with its own test hook (:meth:`CanopenHal.silence`), which stops its
frames for real: a raw python-can bus on the same channel records every frame, and the tests
check that nothing came from the master after the hook.  Times are the bus's own time stamps
(python-can's virtual bus stamps each frame when it is sent) and the emulator's records of what
each drive did, never the time this test thread slept, so a busy host delays the test but not the
figures it checks.
"""

from __future__ import annotations

import dataclasses
import struct
import time
import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest

from server.hal.base import HalFault, HalState
from server.hal.canopen.cia402 import EMCY_HEARTBEAT, EMCY_SYNC_LOST, DriveState, decode_state
from server.hal.canopen.drive_emulator import STANDSTILL_MM_S, DriveEmulator
from server.hal.canopen.hal import CanopenSettings, CanopenStartupError, EmulatedCanopenHal
from server.hal.canopen.settings import DEFAULT_EDS
from tests.server.test_canopen_hal import PLANT, UNITS, cycle, emulated_states

pytestmark = pytest.mark.usefixtures("quiet_collector")  # this process is a bus master in real time

PERIOD_S = 0.002
MASTER_ID = 127
CONSUMER_S = 0.2  # the product's default is 0.1 s; this test process is not real-time, its loop the master
DECEL_MM_S2 = 1000.0
TORQUE_V = 1.5  # moves every axis at ~20-30 mm/s after 0.2 s (K0 20 mm/s per V, less friction)


class Observer:
    """Every frame on the channel, as python-can's virtual bus delivers it (with its send stamp)."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.frames: list[can.Message] = []

    def drain(self) -> list[can.Message]:
        while (msg := self.bus.recv(timeout=0)) is not None:
            self.frames.append(msg)
        return self.frames

    def from_master(self) -> list[can.Message]:
        """SYNC, RPDOs and the master's heartbeat."""
        ids = {0x080, 0x700 + MASTER_ID, 0x201, 0x202, 0x203}
        return [m for m in self.drain() if m.arbitration_id in ids]


def make(*, refuse_abort_option_axes: tuple[int, ...] = ()) -> tuple[EmulatedCanopenHal, Observer]:
    channel = f"test-{uuid.uuid4().hex}"
    observer = Observer(channel)  # first, so that it sees every frame
    emulator = DriveEmulator(
        PLANT,
        PERIOD_S,
        (1, 2, 3),
        DEFAULT_EDS,
        UNITS,
        channel=channel,
        refuse_abort_option_axes=refuse_abort_option_axes,
    )
    settings = CanopenSettings(
        "virtual",
        channel,
        1_000_000,
        (1, 2, 3),
        DEFAULT_EDS,
        UNITS,
        0.05,
        PERIOD_S,
        sdo_timeout_s=0.1,
        master_node_id=MASTER_ID,
        master_heartbeat_s=0.05,
        consumer_heartbeat_s=CONSUMER_S,
        quick_stop_deceleration_mm_s2=DECEL_MM_S2,
    )
    return EmulatedCanopenHal(settings, emulator), observer


@pytest.fixture
def moving() -> Iterator[tuple[EmulatedCanopenHal, Observer]]:
    """Brought up, enabled, every axis moving on TORQUE_V."""
    hal, observer = make()
    hal.start()
    try:
        hal.enable()
        for tick in range(100):
            cycle(hal, tick, TORQUE_V)
        yield hal, observer
    finally:
        hal.close()
        observer.bus.shutdown()


def wait_for_stops(hal: EmulatedCanopenHal, after: tuple[int, ...] = (0, 0, 0), timeout_s: float = 2.0) -> None:
    """Until every drive's first lost-master event past its first ``after[axis]`` has finished its action
    (polling; the figures are not from here)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        events = [hal.emulator.lost_master_events(a) for a in range(3)]
        if all(len(e) > n and e[n].stopped_at is not None for e, n in zip(events, after, strict=True)):
            return
        time.sleep(0.01)


def loss_causes(first: str) -> list[str]:
    """The events one silence leaves: the heartbeat watch reports the loss in any case, so a SYNC
    watch that ran out first is followed by a heartbeat event that takes no action."""
    return ["heartbeat"] if first == "heartbeat" else ["sync", "heartbeat"]


def test_bring_up_tells_every_drive_to_watch_this_master(moving: tuple[EmulatedCanopenHal, Observer]) -> None:
    hal, observer = moving
    assert hal.network is not None
    for node_id in (1, 2, 3):
        sdo = hal.network[node_id].sdo
        assert struct.unpack("<I", sdo.upload(0x1016, 1))[0] == (MASTER_ID << 16) | 200
        assert struct.unpack("<h", sdo.upload(0x6007, 0))[0] == 3
        assert struct.unpack("<I", sdo.upload(0x6085, 0))[0] == DECEL_MM_S2 * UNITS.velocity_units_per_mm_s
    heartbeats = [m for m in observer.from_master() if m.arbitration_id == 0x700 + MASTER_ID]
    assert len(heartbeats) >= 5 and all(bytes(m.data) == b"\x05" for m in heartbeats)  # NMT OPERATIONAL
    gaps = np.diff([m.timestamp for m in heartbeats])
    assert np.median(gaps) == pytest.approx(0.05, abs=0.005)  # the producer period, well inside 0.2 s
    # A master that keeps beating is never taken as lost.
    assert all(not hal.emulator.lost_master_events(a) for a in range(3))


def test_a_silent_master_quick_stops_every_drive_within_two_consumer_periods(
    moving: tuple[EmulatedCanopenHal, Observer],
) -> None:
    hal, observer = moving
    velocity_before = np.abs(hal.velocity_mm_s)
    assert np.all(velocity_before > 5.0), velocity_before
    hal.silence()
    assert hal.silenced_at is not None
    wait_for_stops(hal)
    time.sleep(0.1)  # at rest and staying there
    master = observer.from_master()
    # A real stop: no frame of the master's is stamped after the hook.
    assert master and max(m.timestamp for m in master) <= hal.silenced_at
    last_master_frame = max(m.timestamp for m in master)
    last_beat = max(m.timestamp for m in master if m.arbitration_id == 0x700 + MASTER_ID)
    last_sync = max(m.timestamp for m in master if m.arbitration_id == 0x080)
    # Both watches run out one consumer time after their last frame: the one whose frame came first
    # acts (the heartbeat's, unless the heartbeat thread beat once more after the last SYNC).
    first, first_at, first_code = (
        ("heartbeat", last_beat, EMCY_HEARTBEAT) if last_beat <= last_sync else ("sync", last_sync, EMCY_SYNC_LOST)
    )
    emcy: dict[int, can.Message] = {}
    for m in observer.drain():  # the first EMCY of each drive
        if 0x81 <= m.arbitration_id <= 0x83:
            emcy.setdefault(m.arbitration_id - 0x80, m)
    for axis in range(3):
        events = hal.emulator.lost_master_events(axis)
        e = events[0]
        assert e.cause == first and e.emcy_code == first_code and e.abort_option == 3, events
        assert e.state_before is DriveState.OPERATION_ENABLED and e.state_after is DriveState.SWITCH_ON_DISABLED
        assert e.last_frame_at == pytest.approx(first_at, abs=1e-6)  # the master's last frame the drive watched
        assert e.acted_at - e.last_frame_at >= CONSUMER_S  # not before its consumer time was up
        assert [x.cause for x in events] == loss_causes(first)
        assert e.stopped_at is not None
        assert e.stopped_at - last_master_frame <= 2 * CONSUMER_S, (axis, e.stopped_at - last_master_frame)
        # Down the 0x6085 ramp: no sooner than the ramp from the velocity it had, not much later.
        ramp_s = abs(e.velocity_mm_s) / DECEL_MM_S2
        assert ramp_s <= e.stopped_at - e.acted_at <= ramp_s + 0.05, (axis, e.stopped_at - e.acted_at, ramp_s)
        # The EMCY went out on the bus, with the code and the communication error register.
        code, register = struct.unpack_from("<HB", emcy[axis + 1].data)
        assert (code, register) == (first_code, 0x11)
        # Sent as the drive acted, never before.  The records above are on the emulated plant's
        # time (the watch's look); the EMCY is stamped when the watch thread gets to send it, and
        # in this busy test process that thread was once held 264 ms in between (CI), so the
        # bound after the act is loose: it catches an EMCY that never went out with the stop.
        assert e.acted_at - 1e-3 <= emcy[axis + 1].timestamp <= e.acted_at + 0.5, (axis, emcy[axis + 1], e)
        node = hal.emulator.drives[axis].node
        assert decode_state(struct.unpack("<H", node.get_data(0x6041, 0))[0]) is DriveState.SWITCH_ON_DISABLED
    at_rest = hal.emulator.true_position_mm
    assert np.all(np.abs(hal.emulator.true_velocity_mm_s) < STANDSTILL_MM_S)
    time.sleep(0.1)  # the plant runs on the wall clock while the SYNC is missing: still at rest
    assert np.allclose(hal.emulator.true_position_mm, at_rest, atol=1e-3)


def test_when_the_master_resumes_it_reports_the_quick_stop_and_a_reset_recovers(
    moving: tuple[EmulatedCanopenHal, Observer],
) -> None:
    hal, _ = moving
    hal.silence()
    wait_for_stops(hal)
    hal.resume()
    with pytest.raises(HalFault) as info:
        hal.read(1000)
    fault = info.value
    assert fault.code == "drive_quick_stop"
    # Which watch ran out first (heartbeat or SYNC) depends on which of the master's last two
    # frames came first; the drive's own record says, and the master's report must match it.
    axis = int(fault.message.split("axis ", 1)[1].split(" ", 1)[0])  # the drive the master names
    first = hal.emulator.lost_master_events(axis)[0]
    expected = {"heartbeat": "EMCY 0x8130 (life guard or heartbeat error)", "sync": "EMCY 0x8100 (communication)"}[
        first.cause
    ]
    assert expected in fault.message, (first.cause, fault.message)
    assert "lost this master" in fault.message and "0x6007 = 3" in fault.message
    assert "this master had sent no SYNC for" in fault.message
    assert hal.state is HalState.FAULT
    hal.write(1000, np.full(3, TORQUE_V))  # latched: zero torque
    hal.disable()
    hal.reset()
    assert hal.state is HalState.DISABLED
    hal.enable()
    assert emulated_states(hal) == [DriveState.OPERATION_ENABLED] * 3
    # Watching again (re-armed by the resumed heartbeat): a second silence stops them again.  The
    # enable's last SYNC and the heartbeat thread's last beat race here as they do in the first
    # silence, so each drive adds one event or two, and the first of them acts.
    before = tuple(len(hal.emulator.lost_master_events(a)) for a in range(3))
    hal.silence()
    wait_for_stops(hal, after=before)
    time.sleep(CONSUMER_S + 0.1)  # a heartbeat event behind a SYNC one is due a consumer time after its beat
    for axis in range(3):
        new = hal.emulator.lost_master_events(axis)[before[axis] :]
        assert new and [x.cause for x in new] == loss_causes(new[0].cause), (axis, new)
        assert new[0].state_before is DriveState.OPERATION_ENABLED and new[0].stopped_at is not None, (axis, new)


def test_a_hung_loop_beside_a_live_heartbeat_stops_the_drives_by_the_missing_sync(
    moving: tuple[EmulatedCanopenHal, Observer],
) -> None:
    """Only the SYNC stops (the heartbeat thread beats on): drives in cyclic synchronous mode take
    that as a lost master too, after the same consumer time."""
    hal, observer = moving
    hal.silence(heartbeat=False)
    assert hal.silenced_at is not None
    silenced_at = hal.silenced_at
    wait_for_stops(hal)
    master = observer.from_master()
    last_sync = max(m.timestamp for m in master if m.arbitration_id == 0x080)
    assert last_sync <= silenced_at
    # The heartbeat beat on after the SYNC stopped (well past half the consumer time), so the
    # stop came from the missing SYNC: the drives' own records say so below.
    beats = [m.timestamp for m in master if m.arbitration_id == 0x700 + MASTER_ID]
    assert max(beats) > silenced_at + CONSUMER_S / 2
    for axis in range(3):
        e = hal.emulator.lost_master_events(axis)[0]
        assert e.cause == "sync" and e.emcy_code == EMCY_SYNC_LOST
        assert e.last_frame_at == pytest.approx(last_sync, abs=1e-6)
        assert e.stopped_at is not None and e.stopped_at - last_sync <= 2 * CONSUMER_S
        assert e.state_after is DriveState.SWITCH_ON_DISABLED


def test_a_drive_that_does_not_take_the_abort_option_is_refused() -> None:
    hal, observer = make(refuse_abort_option_axes=(1,))
    try:
        with pytest.raises(CanopenStartupError) as info:
            hal.start()
        assert (
            "axis 1 (node 2): 0x6007:0 (abort connection option code (3: quick stop)) reads back 1, expected 3"
            in str(info.value)
        )
        assert emulated_states(hal) == [DriveState.SWITCH_ON_DISABLED] * 3  # nothing enabled
    finally:
        hal.emulator.close()
        observer.bus.shutdown()


def test_the_consumer_time_is_what_the_settings_say() -> None:
    """A longer consumer time is a later stop: the figure is the drive's, not a constant."""
    hal, observer = make()
    hal.settings = dataclasses.replace(hal.settings, consumer_heartbeat_s=0.3)
    hal.start()
    try:
        hal.enable()
        for tick in range(20):
            cycle(hal, tick, 0.0)
        hal.silence()
        wait_for_stops(hal)
        for axis in range(3):
            e = hal.emulator.lost_master_events(axis)[0]
            assert 0.3 <= e.acted_at - e.last_frame_at <= 2 * 0.3
            assert hal.emulator.drives[axis].consumer_s == 0.3
    finally:
        hal.close()
        observer.bus.shutdown()
