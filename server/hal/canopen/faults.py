"""What the CANopen HAL's watchdogs make of one cycle: each check as a fault with its message, or None.

:meth:`server.hal.canopen.hal.CanopenHal.read` runs them in a fixed order (late TPDOs, an EMCY, the
statuswords, the heartbeats) and latches the first fault; these functions only decide and word it.
Every message names the axis and its node.
"""

from __future__ import annotations

from server.hal.base import HalFault
from server.hal.canopen.cia402 import DriveState
from server.hal.canopen.layout import (
    ABORT_CONNECTION_OPTION,
    HEARTBEAT_TIMEOUT_PERIODS,
    LOST_MASTER_EMCY,
    NMT_OPERATIONAL,
    CanopenSettings,
)

FAULTED = (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)
"""States in which a drive reports a fault of its own."""


def where(axis: int, node_id: int) -> str:
    """``axis 0 (node 1)``: how every message names a drive."""
    return f"axis {axis} (node {node_id})"


def lost_master_message(what: str, gap_s: float, s: CanopenSettings) -> str:
    """``what`` explained as the drive having lost this master; with the master's own SYNC gap
    ``gap_s`` [s] named when it exceeds the drives' consumer heartbeat time."""
    text = (
        f"{what}: the drive lost this master (no heartbeat or SYNC for its consumer time "
        f"{s.consumer_heartbeat_s * 1e3:g} ms) and quick-stopped (0x6007 = {ABORT_CONNECTION_OPTION})"
    )
    if gap_s > s.consumer_heartbeat_s:
        text += f"; this master had sent no SYNC for {gap_s * 1e3:.0f} ms"
    return text


def late_tpdo_fault(late_run: list[int], to_fault: int, ids: tuple[int, ...], deadline_s: float, tick: int) -> HalFault:
    """``tpdo_timeout``: the axes whose run in ``late_run`` (cycles in a row each axis's TPDOs
    missed, one entry per axis) reached ``to_fault``, sent no TPDO within ``deadline_s`` [s] of SYNC
    for that many cycles.  The fault's axis is the one with the longest run (the lowest on a tie)."""
    axes = sorted((a for a, n in enumerate(late_run) if n >= to_fault), key=lambda a: (-late_run[a], a))
    nodes = ", ".join(where(a, ids[a]) for a in axes)
    cycles = late_run[axes[0]]
    message = f"{nodes}: no TPDO within {deadline_s * 1e3:.2f} ms of SYNC for {cycles} cycles in a row at tick {tick}"
    return HalFault("tpdo_timeout", message, axes[0])


def emcy_fault(described: str, axis: int, code: int, gap_s: float, s: CanopenSettings) -> HalFault:
    """The fault of an EMCY (``described``: the decoded EMCY, naming the drive): ``drive_quick_stop``
    when its code says the drive lost this master, else ``drive_fault``."""
    if code in LOST_MASTER_EMCY:
        return HalFault("drive_quick_stop", lost_master_message(described, gap_s, s), axis)
    return HalFault("drive_fault", f"{described}; the drive is in fault", axis)


def drive_state_fault(
    axis: int, node_id: int, state: DriveState, *, enabled: bool, gap_s: float, s: CanopenSettings
) -> HalFault | None:
    """The fault of a drive's reported CiA 402 ``state``: in fault, in quick stop, or (while the HAL
    is ``enabled``) anywhere but operation enabled; None if it is where it should be."""
    name = where(axis, node_id)
    if state in FAULTED:
        return HalFault("drive_fault", f"{name}: the drive reports {state} (no EMCY received)", axis)
    if state is DriveState.QUICK_STOP_ACTIVE:
        what = f"{name}: the drive is in quick stop (no EMCY received)"
        return HalFault("drive_quick_stop", lost_master_message(what, gap_s, s), axis)
    if enabled and state is not DriveState.OPERATION_ENABLED:
        return HalFault("drive_disabled", f"{name}: the drive left operation enabled, it is {state}", axis)
    return None


def heartbeat_fault(axis: int, node_id: int, age_s: float, nmt_state: int, s: CanopenSettings) -> HalFault | None:
    """``node_lost`` when the node's last heartbeat is ``age_s`` [s] old, more than
    :data:`HEARTBEAT_TIMEOUT_PERIODS` producer periods; ``node_state`` when its heartbeat reports an
    NMT state other than OPERATIONAL; else None."""
    if age_s > HEARTBEAT_TIMEOUT_PERIODS * s.heartbeat_period_s:
        return HalFault(
            "node_lost",
            f"{where(axis, node_id)}: no heartbeat for {age_s * 1e3:.0f} ms (producer time "
            f"{s.heartbeat_period_s * 1e3:g} ms)",
            axis,
        )
    if nmt_state != NMT_OPERATIONAL:
        return HalFault(
            "node_state",
            f"{where(axis, node_id)}: NMT state {nmt_state} in its heartbeat, not "
            "OPERATIONAL (5): the node reset or was stopped",
            axis,
        )
    return None
