"""The emulated drives' parts: one drive's state, the records the emulator keeps, the bus units,
and reading a drive's object dictionary (values and PDO mappings) as :class:`DriveEmulator` does.

:class:`~server.hal.canopen.drive_emulator.DriveEmulator` (the behaviour) is built from these.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass, field
from typing import Literal, get_args

import canopen
from canopen.objectdictionary import ODVariable

from arcsync_core.errors import ParameterError
from arcsync_core.plant import PlantParams
from server.hal.canopen import cia402
from server.hal.canopen.cia402 import DriveState

log = logging.getLogger("arcsync.emulator")

EmulatorFaultKind = Literal["drive_fault", "node_loss", "heartbeat_loss", "late_tpdo"]
EMULATOR_FAULT_KINDS: tuple[EmulatorFaultKind, ...] = get_args(EmulatorFaultKind)
DEFAULT_EMCY_CODE = 0x2310
"""Continuous over-current: the drive fault an injection raises when no code is given."""

SYNC_COB_ID = 0x080
NMT_STATE_OPERATIONAL = 5
NMT_STATE_INITIALISING = 0
NMT_STATE_PRE_OPERATIONAL = 127

FREE_RUN_AFTER_PERIODS = 3
"""A lost master with no SYNC for this many periods puts the plant on the wall clock."""
WATCH_PERIOD_S = 0.002
"""How often the watchdog thread checks the master's frames [s] (a few % of a consumer time)."""
QUICK_STOP_GAIN_V_S_MM = 0.5
"""The emulated drive's own velocity-loop gain during a quick stop [V per mm/s].  For the plant's
θ1 ≥ 0.0014 V·s²/mm, θ2 ≤ 0.09 V·s/mm stepped at 2 ms the closed loop's pole per step stays in
[0.2, 0.75]: well damped, no ringing against the ramp."""
STANDSTILL_MM_S = 0.5
"""A quick stop is complete when its ramp is at 0 and the axis is slower than this [mm/s]."""
QUICK_STOP_SETTLE_S = 0.2
"""Longest a quick stop waits at the end of its ramp for standstill before it disables anyway [s]."""

# What each mappable object is in the emulator and how it packs ('<' little endian, CANopen's order).
PACK = {3: "h", 4: "i", 5: "B", 6: "H", 7: "I", 2: "b"}  # CANopen data type -> struct code


@dataclass(frozen=True)
class DriveUnits:
    """How the drives' integers map to the sim HAL's units (shared with the master).

    ``counts_per_mm`` [counts/mm] of 0x6064; ``velocity_units_per_mm_s`` [units per mm/s] of
    0x606C; ``torque_per_mille_per_v`` [‰ of rated torque per V] of 0x6071 and 0x6077.
    """

    counts_per_mm: float
    velocity_units_per_mm_s: float
    torque_per_mille_per_v: float


@dataclass
class PdoMap:
    """One PDO as a drive has it mapped: COB-ID, transmission type, struct layout, objects."""

    cob_id: int
    transmission_type: int
    layout: struct.Struct
    objects: tuple[int, ...]  # object indices, in order


@dataclass
class Drive:
    """One emulated drive: its node, CiA 402 state, latched command and injected faults."""

    axis: int
    node_id: int
    node: canopen.LocalNode
    state: DriveState = DriveState.SWITCH_ON_DISABLED
    controlword: int = 0
    previous_controlword: int = 0
    pending_controlword: int = 0
    pending_torque: int = 0
    pending_at: float = 0.0  # bus time stamp [s] of the RPDO that brought pending_torque
    torque_per_mille: int = 0
    error_code: int = 0
    rpdos: list[PdoMap] = field(default_factory=list)
    tpdos: list[PdoMap] = field(default_factory=list)
    silent: bool = False
    fault_pending: int | None = None
    late_cycles: int = 0
    refuse_mode: bool = False
    mode_display: int = 0
    consumer_node: int = 0  # 0x1016 sub 1: the heartbeat producer this drive watches (0: none)
    consumer_s: float = 0.0  # and its consumer time [s] (0: not watching)
    heartbeat_armed: bool = False  # a heartbeat of consumer_node has come since 0x1016 was written
    abort_option: int = cia402.ABORT_FAULT  # 0x6007 (the EDS default)
    refuse_abort_option: bool = False
    quick_stop_mm_s2: float = 1000.0  # 0x6085 in mm/s² (set from the EDS default at start)
    ramp: Ramp | None = None  # the quick stop in progress
    lost_master: list[LostMasterEvent] = field(default_factory=list)


@dataclass
class LostMasterEvent:
    """What a drive did when it took its master as lost.  Times [s] are ``time.time()``, the clock
    python-can's virtual bus stamps frames with.

    ``last_frame_at``: the master's last heartbeat (``cause`` "heartbeat") or SYNC ("sync") the
    drive received; ``acted_at``: when it sent the EMCY and began its 0x6007 action;
    ``velocity_mm_s`` its axis's velocity then; ``stopped_at``: when that action left it disabled
    (switch on disabled or fault), at rest for a quick stop; None while ramping or with no action.
    """

    cause: Literal["heartbeat", "sync"]
    last_frame_at: float
    acted_at: float
    emcy_code: int
    state_before: DriveState
    abort_option: int
    velocity_mm_s: float
    stopped_at: float | None = None
    state_after: DriveState | None = None


@dataclass(frozen=True)
class SyncRecord:
    """What the drives did at one SYNC (their own record, for tests of timing on a busy host).

    ``sync_no`` counts SYNCs from 1; ``sync_at`` [s] the SYNC's bus time stamp; ``position_mm``
    (3,) the true position there, before the torques latched at it act; ``torque_per_mille`` (3,)
    the torques latched at it, applied until the next; ``rpdo_at`` (3,) [s] the bus time stamp of
    the RPDO each latched torque came in (0: none yet).
    """

    sync_no: int
    sync_at: float
    position_mm: tuple[float, float, float]
    torque_per_mille: tuple[int, int, int]
    rpdo_at: tuple[float, float, float]


SYNC_RECORDS = 2000
"""SYNCs the emulator keeps records of (4 s at 500 Hz)."""


@dataclass
class Ramp:
    """A quick stop in progress: the velocity reference [mm/s] falling to 0 at ``decel_mm_s2``."""

    velocity_mm_s: float
    decel_mm_s2: float
    event: LostMasterEvent
    at_zero_since: float | None = None


def od_variable(node: canopen.LocalNode, index: int, subindex: int) -> ODVariable:
    obj = node.object_dictionary[index]
    var: ODVariable = obj if isinstance(obj, ODVariable) else obj[subindex]
    return var


def type_code(var: ODVariable) -> str:
    """The struct code of a variable's CANopen data type (every mappable one the EDS has)."""
    assert var.data_type is not None, f"0x{var.index:04X} has no data type in the EDS"
    return PACK[var.data_type]


def od_value(drive: Drive, index: int, subindex: int) -> int:
    """The integer value of object ``index``:``subindex`` in ``drive``'s object dictionary."""
    var = od_variable(drive.node, index, subindex)
    raw = drive.node.get_data(index, subindex)
    value: int = struct.unpack("<" + type_code(var), raw)[0]
    return value


def read_mapping(drive: Drive, comm_index: int, map_index: int) -> PdoMap | None:
    """The PDO ``drive`` has at communication object ``comm_index`` and mapping ``map_index`` as
    the master wrote them; None if the PDO is not valid or a mapped length is wrong."""
    cob_id = od_value(drive, comm_index, 1)
    if cob_id & 0x8000_0000:
        return None  # PDO not valid
    count = od_value(drive, map_index, 0)
    objects = []
    codes = "<"
    for sub in range(1, count + 1):
        entry = od_value(drive, map_index, sub)
        index, subindex, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        var = od_variable(drive.node, index, subindex)
        if len(var) != bits:
            log.warning("node %d: mapping 0x%08X has a wrong length; PDO ignored", drive.node_id, entry)
            return None
        objects.append(index)
        codes += type_code(var)
    return PdoMap(cob_id & 0x7FF, od_value(drive, comm_index, 2), struct.Struct(codes), tuple(objects))


def check_units_match(plant: PlantParams, units: DriveUnits) -> None:
    """Refuse units that would make the emulated encoder disagree with the plant's (ParameterError)."""
    q = plant.encoder_mm_per_count
    if q > 0 and not math.isclose(units.counts_per_mm * q, 1.0, rel_tol=1e-6):
        raise ParameterError(
            f"hal.canopen.units.counts_per_mm: {units.counts_per_mm} must be 1/{q:.6g} = "
            f"{1 / q:.6g} counts/mm, the plant's encoder, for emulated drives"
        )
