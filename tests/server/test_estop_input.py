"""The HAL's e-stop input, acted on by the machine in the period it is read, with no API at all.

The sim HAL's input and the emulated CANopen drives' 0x60FD bit (the real canopen stack on both
sides of python-can's virtual bus) drive an in-process machine; the service-level test with the
API process stopped is in test_edge_service.py.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from server.config.building import build
from server.hal.canopen.busload import frame_bits
from server.hal.canopen.drive_emulator import DriveEmulator, DriveUnits
from server.hal.canopen.hal import CanopenSettings, EmulatedCanopenHal, cycle_frame_bytes
from server.hal.canopen.settings import DEFAULT_EDS
from server.hal.sim import FaultSpec, SimHal
from server.machine.commands import Enable, QueueMove, Reset
from server.machine.machine import Machine
from server.machine.moves import MoveRequest
from server.machine.refusal import CommandRefused
from server.machine.safety import safety_limits
from server.machine.trace import COL, STATE_CODES, MachineState
from tests.paths import CANOPEN_VIRTUAL, REFERENCE

CFG, SCENARIO, CONTROLLERS = build(REFERENCE)


def sim_machine(faults: tuple[FaultSpec, ...] = ()) -> Machine:
    hal = SimHal.from_seed(SCENARIO.plant, SCENARIO.sample_period_s, 0, faults=faults)
    return Machine(
        hal,
        CONTROLLERS,
        CFG.loop.controller,
        SCENARIO.estimator,
        safety_limits(CFG),
        SCENARIO.sample_period_s,
        CFG.loop.settle_s,
    )


def estop_events(machine: Machine) -> list[dict[str, object]]:
    return [e for e in machine.events if e.get("type") == "estop"]


def test_a_timed_sim_input_latches_estop_in_the_tick_it_goes_active() -> None:
    at_s = 0.5
    machine = sim_machine((FaultSpec("estop_input", at_s=at_s),))
    machine.handle(Enable())
    machine.handle(QueueMove(MoveRequest(1, (30.0, 30.0, 30.0), "cycloidal", 1.0)))
    rows = np.array([machine.cycle() for _ in range(1000)])
    first = round(at_s / machine.dt_s)
    states = rows[:, COL["state"]]
    estop_code = STATE_CODES[MachineState.ESTOP]
    assert all(states[first:] == estop_code) and all(states[:first] != estop_code)
    assert machine.state is MachineState.ESTOP
    assert [(e["source"], e["tick"]) for e in estop_events(machine)] == [("hal_input", first)]
    # Category 1: the axes were moving and are brought to rest, then the torque goes.
    assert np.all(np.abs(rows[-1, COL["velocity_mm_s_0"] : COL["velocity_mm_s_0"] + 3]) < 1.0)
    assert np.all(rows[-1, COL["command_v_0"] : COL["command_v_0"] + 3] == 0.0)


def test_a_held_input_refuses_the_reset_and_release_lets_it_rest() -> None:
    machine = sim_machine()
    hal = machine.hal
    assert isinstance(hal, SimHal)
    hal.press_estop()
    machine.cycle()
    assert machine.state is MachineState.ESTOP
    with pytest.raises(CommandRefused, match="e-stop input is still active"):
        machine.handle(Reset())
    machine.cycle()
    assert machine.state is MachineState.ESTOP  # still pressed: nothing lets it run
    hal.release_estop()
    machine.handle(Reset())
    for _ in range(3):
        machine.cycle()
    assert machine.state is MachineState.DISABLED
    assert [e["source"] for e in estop_events(machine)] == ["hal_input"]


# ---- CANopen: 0x60FD in TPDO2 ---------------------------------------------------------------
PERIOD_S = 0.002
_, CAN_SCENARIO, CAN_CONTROLLERS = build(CANOPEN_VIRTUAL)
CAN_CFG = build(CANOPEN_VIRTUAL)[0]
UNITS = DriveUnits(1.0 / CAN_SCENARIO.plant.encoder_mm_per_count, 1000.0, 200.0)
ESTOP_BIT = 16


@pytest.fixture
def can_machine() -> Iterator[Machine]:
    channel = f"test-{uuid.uuid4().hex}"
    emulator = DriveEmulator(CAN_SCENARIO.plant, PERIOD_S, (1, 2, 3), DEFAULT_EDS, UNITS, channel=channel)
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
        consumer_heartbeat_s=1.0,
        estop_input_bit=ESTOP_BIT,
        estop_input_axes=(1,),
    )
    hal = EmulatedCanopenHal(settings, emulator)
    hal.start()
    machine = Machine(
        hal,
        CAN_CONTROLLERS,
        CAN_CFG.loop.controller,
        CAN_SCENARIO.estimator,
        safety_limits(CAN_CFG),
        PERIOD_S,
        CAN_CFG.loop.settle_s,
    )
    try:
        yield machine
    finally:
        hal.close()


def paced_cycle(machine: Machine) -> np.ndarray:
    t0 = time.perf_counter()
    row = machine.cycle()
    time.sleep(max(0.0, PERIOD_S - (time.perf_counter() - t0)))
    return row


def test_the_drive_input_bit_latches_estop_within_two_cycles(can_machine: Machine) -> None:
    hal = can_machine.hal
    assert isinstance(hal, EmulatedCanopenHal)
    # The master mapped 0x60FD (32 bits) into TPDO2 after the statusword, and read it healthy (NC: 1).
    assert not hal.estop_input()
    assert hal.emulator.digital_inputs(1) >> ESTOP_BIT & 1 == 1
    can_machine.handle(Enable())
    for _ in range(50):
        paced_cycle(can_machine)
    assert can_machine.state is MachineState.ENABLED
    pressed_at = can_machine.tick
    hal.set_estop_circuit(True, axis=1)  # the NC contact opens: the bit reads 0 from the next SYNC
    latched_at = None
    for _ in range(20):
        row = paced_cycle(can_machine)
        if row[COL["state"]] == STATE_CODES[MachineState.ESTOP]:
            latched_at = int(row[COL["tick"]])
            break
    assert latched_at is not None, "no e-stop within 20 cycles of opening the circuit"
    # The drive reports the input at the next SYNC; the master reads that SYNC's TPDOs in the cycle
    # after the press, or (a TPDO past its deadline on this host) one cycle later.
    assert latched_at - pressed_at <= 2, (pressed_at, latched_at)
    assert [(e["source"], e["tick"]) for e in estop_events(can_machine)] == [("hal_input", latched_at)]
    # A broken wire reads as pressed too: closing the circuit again is what releases it.
    hal.set_estop_circuit(False, axis=1)
    for _ in range(5):
        paced_cycle(can_machine)
    assert not hal.estop_input()


def test_the_bus_load_counts_the_digital_inputs() -> None:
    # TPDO2 grows from the statusword (2 bytes) to statusword + 0x60FD (6 bytes) on every drive.
    assert cycle_frame_bytes() == [0, 4, 4, 4, 8, 8, 8, 2, 2, 2]
    assert cycle_frame_bytes(True) == [0, 4, 4, 4, 8, 8, 8, 6, 6, 6]
    base = CanopenSettings("virtual", "x", 1_000_000, (1, 2, 3), DEFAULT_EDS, UNITS, 0.1, PERIOD_S)
    with_input = CanopenSettings(
        "virtual", "x", 1_000_000, (1, 2, 3), DEFAULT_EDS, UNITS, 0.1, PERIOD_S, estop_input_bit=ESTOP_BIT
    )
    extra_bits = 3 * (frame_bits(6) - frame_bits(2))
    assert with_input.bus_load().bits_per_cycle_worst - base.bus_load().bits_per_cycle_worst == extra_bits == 120
    assert base.bus_load().load == pytest.approx(0.4877, abs=1e-3)  # README: 49 % at 500 Hz
    assert with_input.bus_load().load == pytest.approx(0.5477, abs=1e-3)
