"""Bringing one drive up over SDO: check it is a CiA 402 device, configure it, read it all back.

Runs at start-up only, in PRE-OPERATIONAL, before any PDO flows (a round trip is ~0.2 ms, far too
slow for the cycle).  The configuration: mode 10 (cyclic synchronous torque), the PDO mappings of
:mod:`server.hal.canopen.layout`, the producer heartbeat, the cycle period, the quick stop
deceleration, the abort connection option (quick stop) and last the consumer heartbeat that makes
the drive watch this master.
"""

from __future__ import annotations

import struct

import canopen
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from server.hal.canopen import cia402
from server.hal.canopen.cia402 import DriveState
from server.hal.canopen.layout import (
    ABORT_CONNECTION_OPTION,
    RPDO1_MAP,
    SYNCHRONOUS,
    TPDO1_MAP,
    TPDO2_INPUTS_MAP,
    TPDO2_MAP,
    CanopenSettings,
    CanopenStartupError,
)


def configure_node(
    network: canopen.Network, s: CanopenSettings, axis: int, node_id: int
) -> tuple[DriveState, int | None]:
    """Add node ``node_id`` (axis ``axis``) to ``network`` and configure it over SDO, reading every
    value back; its CiA 402 state and, with an e-stop input configured, its digital inputs 0x60FD.

    Raises :class:`CanopenStartupError` naming the axis, the node and the object when the node does
    not answer, is not a CiA 402 drive, refuses a write or reads back something else.
    """
    node = canopen.RemoteNode(node_id, str(s.eds_path))
    node.sdo.RESPONSE_TIMEOUT = s.sdo_timeout_s
    network.add_node(node)
    where = f"axis {axis} (node {node_id})"
    node.nmt.send_command(0x80)  # PRE-OPERATIONAL: SDO configuration, no PDO
    try:
        device_type = struct.unpack("<I", node.sdo.upload(0x1000, 0))[0]
    except SdoCommunicationError:
        raise CanopenStartupError(
            f"{where}: does not answer (no SDO reply to 0x1000 within {s.sdo_timeout_s:g} s): check hal.canopen."
            f"node_ids, the bitrate, the wiring and the drive's power"
        ) from None
    if device_type & 0xFFFF != cia402.DEVICE_PROFILE_402:
        raise CanopenStartupError(
            f"{where}: device type 0x{device_type:08X} is not a CiA 402 drive "
            f"(profile {device_type & 0xFFFF}, expected 402)"
        )
    period_us = round(s.sample_period_s * 1e6)
    heartbeat_ms = round(s.heartbeat_period_s * 1e3)
    writes: list[tuple[int, int, str, int, str]] = [
        (0x6060, 0, "<b", cia402.MODE_CYCLIC_SYNC_TORQUE, "modes of operation"),
        (0x1006, 0, "<I", period_us, "communication cycle period [µs]"),
    ]
    for comm, mapping, cob_id, entries in (
        (0x1400, 0x1600, 0x200 + node_id, RPDO1_MAP),
        (0x1800, 0x1A00, 0x180 + node_id, TPDO1_MAP),
        (0x1801, 0x1A01, 0x280 + node_id, TPDO2_MAP if s.estop_input_bit is None else TPDO2_INPUTS_MAP),
    ):
        label = f"{'RPDO' if comm < 0x1800 else 'TPDO'}{(comm & 0xFF) + 1}"
        writes.append((comm, 1, "<I", 0x8000_0000 | cob_id, f"{label} COB-ID (disabled while mapping)"))
        writes.append((comm, 2, "<B", SYNCHRONOUS, f"{label} transmission type"))
        writes.append((mapping, 0, "<B", 0, f"{label} mapping count (cleared)"))
        writes += [(mapping, k + 1, "<I", e, f"{label} mapped object {k + 1}") for k, e in enumerate(entries)]
        writes.append((mapping, 0, "<B", len(entries), f"{label} mapping count"))
        writes.append((comm, 1, "<I", cob_id, f"{label} COB-ID"))
    writes.append((0x1401, 1, "<I", 0x8000_0000 | (0x300 + node_id), "RPDO2 COB-ID (unused: disabled)"))
    writes.append((0x1017, 0, "<H", heartbeat_ms, "producer heartbeat time [ms]"))
    decel = round(s.quick_stop_deceleration_mm_s2 * s.units.velocity_units_per_mm_s)
    writes.append((0x6085, 0, "<I", decel, "quick stop deceleration [velocity units/s]"))
    writes.append((0x6007, 0, "<h", ABORT_CONNECTION_OPTION, "abort connection option code (3: quick stop)"))
    # Last: from here on the drive watches this master's heartbeat.
    consumer = (s.master_node_id << 16) | round(s.consumer_heartbeat_s * 1e3)
    writes.append((0x1016, 1, "<I", consumer, "consumer heartbeat time (master node id << 16 | ms)"))
    for index, sub, fmt, value, what in writes:
        try:
            node.sdo.download(index, sub, struct.pack(fmt, value))
        except (SdoAbortedError, SdoCommunicationError) as exc:
            raise CanopenStartupError(
                f"{where}: writing 0x{index:04X}:{sub} ({what}) = {value} failed: {exc}"
            ) from None
    # Read back the final value of everything written, and the mode the drive now displays.
    final: dict[tuple[int, int], tuple[str, int, str]] = {}
    for index, sub, fmt, value, what in writes:
        final[(index, sub)] = (fmt, value, what)
    final[(0x6061, 0)] = ("<b", cia402.MODE_CYCLIC_SYNC_TORQUE, "modes of operation display")
    for (index, sub), (fmt, value, what) in final.items():
        try:
            got = struct.unpack(fmt, node.sdo.upload(index, sub)[: struct.calcsize(fmt)])[0]
        except (SdoAbortedError, SdoCommunicationError) as exc:
            raise CanopenStartupError(f"{where}: reading back 0x{index:04X}:{sub} ({what}) failed: {exc}") from None
        if got != value:
            hint = " (cyclic synchronous torque: does the drive support mode 10?)" if index == 0x6061 else ""
            raise CanopenStartupError(
                f"{where}: 0x{index:04X}:{sub} ({what}) reads back {got}, expected {value}{hint}; refusing to run"
            )
    status = struct.unpack("<H", node.sdo.upload(0x6041, 0))[0]
    inputs = None if s.estop_input_bit is None else struct.unpack("<I", node.sdo.upload(0x60FD, 0)[:4])[0]
    return cia402.decode_state(status), inputs
