"""The bus as arcsync lays it out: the PDO mapping every drive gets, the frames of one cycle, the
HAL's settings and the bus-load check they must pass before anything is sent."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from arcsync_core.errors import ArcsyncError
from arcsync_core.plant import N_AXES
from server.hal.canopen import cia402
from server.hal.canopen.busload import MAX_BUS_LOAD, BusLoad, cyclic_load
from server.hal.canopen.drive_emulator import DriveUnits

SYNC_COB_ID = 0x080
NMT_OPERATIONAL = 5

# The PDO layout arcsync writes to every drive (COB-IDs are the CiA 301 pre-defined ones).
RPDO1 = struct.Struct("<Hh")  # controlword 0x6040, target torque 0x6071 [‰]
TPDO1 = struct.Struct("<ii")  # position actual 0x6064 [counts], velocity actual 0x606C [units]
TPDO2 = struct.Struct("<H")  # statusword 0x6041
# With an e-stop input configured, TPDO2 also carries the digital inputs 0x60FD (CiA 402): the
# input then arrives with the statusword in every cycle, at no extra frame (4 more bytes each).
TPDO2_INPUTS = struct.Struct("<HI")  # statusword 0x6041, digital inputs 0x60FD
RPDO1_MAP = (0x60400010, 0x60710010)
TPDO1_MAP = (0x60640020, 0x606C0020)
TPDO2_MAP = (0x60410010,)
TPDO2_INPUTS_MAP = (0x60410010, 0x60FD0020)
SYNCHRONOUS = 1  # transmission type: every SYNC


def cycle_frame_bytes(digital_inputs: bool = False) -> list[int]:
    """Data bytes of every frame of one cycle: SYNC, 3 RPDOs, 3 + 3 TPDOs (TPDO2 with 0x60FD
    when ``digital_inputs``)."""
    tpdo2 = TPDO2_INPUTS if digital_inputs else TPDO2
    return [0] + [RPDO1.size] * N_AXES + [TPDO1.size] * N_AXES + [tpdo2.size] * N_AXES


ABORT_CONNECTION_OPTION = cia402.ABORT_QUICK_STOP
"""What every drive is told to do when it loses this master (0x6007)."""
LOST_MASTER_EMCY = (cia402.EMCY_HEARTBEAT, cia402.EMCY_SYNC_LOST)
"""EMCY codes with which a drive says it lost this master's heartbeat or SYNC."""

HEARTBEAT_TIMEOUT_PERIODS = 2.0
"""A node is lost after this many heartbeat producer periods without one (so the fault comes
between 1 and 2 periods after the last heartbeat a dead node would have sent, within 3)."""


class CanopenStartupError(ArcsyncError):
    """The bus or a drive is not as the config says: the HAL refuses to run (nothing was enabled)."""


@dataclass(frozen=True)
class CanopenSettings:
    """What the HAL needs from ``hal.canopen`` in the config (see ``server.config.CanopenConfig``).

    ``node_ids`` per axis (3,); ``eds_path`` the drives' EDS; ``heartbeat_period_s`` [s] the
    producer time written to 0x1017; ``sample_period_s`` [s] the loop period (SYNC period);
    ``tpdo_deadline_fraction`` of the period after SYNC by which the TPDOs must be in;
    ``late_tpdo_cycles_to_fault`` late cycles in a row of one drive that make the fault; ``sdo_timeout_s`` [s]
    per SDO request at bring-up; ``command_limit_v`` [V] the controller's command range.
    ``master_node_id`` the node id of this master's heartbeat, sent every ``master_heartbeat_s`` [s];
    ``consumer_heartbeat_s`` [s] how long each drive waits without it (or without SYNC, enabled)
    before it quick-stops at ``quick_stop_deceleration_mm_s2`` [mm/s²].
    ``silence_after_enable_s`` [s] / ``silence_s`` [s]: a test of that (emulated drives only): this long
    after the first enable the master's read blocks for ``silence_s`` sending nothing (None: never).
    """

    interface: str
    channel: str
    bitrate_bit_s: int
    node_ids: tuple[int, int, int]
    eds_path: Path
    units: DriveUnits
    heartbeat_period_s: float
    sample_period_s: float
    tpdo_deadline_fraction: float = 0.9
    late_tpdo_cycles_to_fault: int = 10
    sdo_timeout_s: float = 0.3
    state_change_timeout_s: float = 0.5
    command_limit_v: float = 10.0
    master_node_id: int = 127
    master_heartbeat_s: float = 0.02
    consumer_heartbeat_s: float = 0.1
    quick_stop_deceleration_mm_s2: float = 1000.0
    silence_after_enable_s: float | None = None
    silence_s: float = 0.0
    estop_input_bit: int | None = None
    """The bit of 0x60FD (digital inputs) the e-stop circuit is wired to, None: no such input."""
    estop_input_normally_closed: bool = True
    """NC contact: the bit is 1 while the circuit is closed (healthy); 0 (pressed, or a broken wire)
    is an e-stop.  False: a normally-open contact, 1 is an e-stop (a broken wire goes unseen)."""
    estop_input_axes: tuple[int, ...] = (0, 1, 2)
    """The axes whose drive has the circuit wired to its input; any one active is an e-stop."""

    def bus_load(self) -> BusLoad:
        return cyclic_load(
            cycle_frame_bytes(self.estop_input_bit is not None),
            1.0 / self.sample_period_s,
            self.bitrate_bit_s,
            N_AXES,
            self.heartbeat_period_s,
        )


def check_bus_load(settings: CanopenSettings) -> BusLoad:
    """The cyclic load of ``settings``; :class:`CanopenStartupError` with the figures above 70 %."""
    load = settings.bus_load()
    if load.load > MAX_BUS_LOAD:
        raise CanopenStartupError(
            f"hal.canopen: bus load {100 * load.load:.1f} % exceeds {100 * MAX_BUS_LOAD:.0f} %: {load.describe()}; "
            f"this layout fits up to {load.highest_rate_hz:.0f} Hz at this bitrate (raise bitrate or lower the rate)"
        )
    return load
