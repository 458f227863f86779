"""Three emulated CiA 402 servo drives on a python-can bus, for tests and for people without hardware.

Each drive is a canopen ``LocalNode`` loading the same EDS as the master.  A ``LocalNode`` is a
toolbox, not a device: it sends no TPDO on SYNC, does not copy received RPDO data into its object
dictionary and accepts PDOs in any NMT state.  This module adds what a real drive does:

- NMT: boot-up message, then PRE-OPERATIONAL; PDOs only in OPERATIONAL, where the PDO mappings
  the master wrote over SDO are read from the object dictionary (on every entry to OPERATIONAL:
  a drive takes its mapping when it starts, not while it runs).
- Synchronous RPDOs (transmission type 0-240) are stored on receipt and applied at the next
  SYNC; synchronous TPDOs are sent on every SYNC.  So a command sent after SYNC k acts from
  SYNC k+1: the one-cycle command lag of a real drive.
- The CiA 402 power state machine on the controlword (:mod:`server.hal.cia402`), mode of
  operation 0x6060 with its display 0x6061 (cyclic synchronous torque only), EMCY on a fault.
- The plant: :mod:`arcsync_core.plant`, the same model, trial draw and noise stream as the sim HAL
  (:class:`server.hal.sim.SimHal`), stepped once per SYNC by the sample period.  The three drives
  share one vectorised (1, 3) plant so that the draw is bit for bit the sim HAL's.

At SYNC n the plant is advanced over [n-1, n] with the torque latched at SYNC n-1, its encoder
read into the TPDOs, and the torques received since latched for [n, n+1].  Plant time is the
SYNC count times the period (extra SYNCs during enabling advance it too).

A lost master (CiA 301 heartbeat consumer 0x1016, CiA 402 abort connection option 0x6007): each
drive whose 0x1016 sub 1 names a producer watches that node's heartbeat, from the first one it
receives after the write.  A drive in operation enabled also watches the SYNC.  When the heartbeat
(or, enabled, the SYNC) has been absent for longer than the consumer time, the drive sends EMCY
0x8130 (heartbeat; 0x8100 for the SYNC) and, if it was in operation enabled, performs the 0x6007
action: 1 fault, 2 disable voltage (the axis coasts), 3 quick stop: QUICK STOP ACTIVE while its
own velocity loop (a P loop, saturating at 0x6072) follows a ramp from the velocity it had to
rest at 0x6085, then SWITCH ON DISABLED.  Only a disable-voltage command cuts the ramp short.
Each event is recorded with the bus's time stamps (:meth:`DriveEmulator.lost_master_events`).

Plant time is the SYNC count × period, so a late SYNC (a busy host) slows the plant with the
master's loop, whose own time is its tick count, rather than letting it run ahead.  A lost master
is different: when a drive acts on it with the SYNC missing, the plant is caught up to the wall
clock on the torques held since the last SYNC (the motor did not wait), and a watchdog thread
steps it on the wall clock from then on (ramps recomputed every period) until the next SYNC,
which catches up to its own time stamp before it takes over again.

Faults on demand (:meth:`DriveEmulator.inject`), applied at the next SYNC:
``drive_fault`` (FAULT with an EMCY code; a fault reset clears it), ``node_loss`` (the node falls
silent: no PDO, SDO, NMT or heartbeat; persistent), ``heartbeat_loss`` (heartbeats stop, PDOs go
on; persistent), ``late_tpdo`` (the drive's TPDOs go out ``cycles`` times late, ``late_delay_s``
after SYNC: past the master's deadline, which rejects frames stamped after it).

Units on the bus: position 0x6064 in encoder counts, velocity 0x606C in ``velocity_units_per_mm_s``
units, torque 0x6071/0x6077 in ‰ of rated torque with ``torque_per_mille_per_v`` ‰ per volt of
the sim HAL's command.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import canopen
import numpy as np

from arcsync_core.errors import ParameterError
from arcsync_core.plant import (
    N_AXES,
    FloatArray,
    PlantParams,
    PlantState,
    PlantTruth,
    dac_output,
    encoder_read,
    plant_step,
    trial_truth,
)
from arcsync_core.warmup import warm_up
from server.hal.canopen import cia402
from server.hal.canopen.cia402 import DriveState
from server.hal.canopen.emulated_drive import (
    DEFAULT_EMCY_CODE,
    EMULATOR_FAULT_KINDS,
    FREE_RUN_AFTER_PERIODS,
    NMT_STATE_INITIALISING,
    NMT_STATE_OPERATIONAL,
    NMT_STATE_PRE_OPERATIONAL,
    QUICK_STOP_GAIN_V_S_MM,
    QUICK_STOP_SETTLE_S,
    STANDSTILL_MM_S,
    SYNC_COB_ID,
    SYNC_RECORDS,
    WATCH_PERIOD_S,
    Drive,
    DriveUnits,
    EmulatorFaultKind,
    LostMasterEvent,
    PdoMap,
    Ramp,
    SyncRecord,
    check_units_match,
    od_value,
    od_variable,
    read_mapping,
    type_code,
)

__all__ = [
    "DEFAULT_EMCY_CODE",
    "EMULATOR_FAULT_KINDS",
    "STANDSTILL_MM_S",
    "DriveEmulator",
    "DriveUnits",
    "EmulatorFaultKind",
    "LostMasterEvent",
    "SyncRecord",
    "check_units_match",
]

log = logging.getLogger("arcsync.emulator")


class DriveEmulator:
    """Three emulated CiA 402 drives (one per axis) on ``interface``/``channel``; see the module docstring.

    ``node_ids`` (3,) are the drives' node ids; ``eds_path`` the EDS both sides load.  The plant is
    trial ``trial`` of the seed's draw (:func:`arcsync_core.plant.trial_truth`, as
    ``SimHal.from_seed``), at rest at ``start_mm`` [mm] (3,).  ``refuse_mode_axes``: drives that accept a write
    of 0x6060 but keep displaying their old mode (to test the master's read-back).
    ``late_delay_s`` [s]: how long after SYNC a ``late_tpdo`` fault sends the TPDOs (default 0.91
    period: just past a 0.9 deadline, well before the next SYNC).  ``refuse_abort_option_axes``:
    drives that accept a write of 0x6007 but keep (and read back) their own option 1 (fault).
    """

    def __init__(
        self,
        plant: PlantParams,
        sample_period_s: float,
        node_ids: tuple[int, int, int],
        eds_path: Path,
        units: DriveUnits,
        *,
        channel: str,
        interface: str = "virtual",
        seed: int = 0,
        trial: int = 0,
        start_mm: FloatArray | None = None,
        refuse_mode_axes: tuple[int, ...] = (),
        late_delay_s: float | None = None,
        refuse_abort_option_axes: tuple[int, ...] = (),
    ) -> None:
        if len(node_ids) != N_AXES:
            raise ParameterError(f"node_ids: {node_ids} must be {N_AXES} node ids")
        # The plant's compiled step is loaded (or compiled) now, before the drives' threads run:
        # loaded on their first SYNC instead, it held the interpreter 50-300 ms and the drives
        # missed their master's heartbeat (a no-op where the loop process has warmed it up).
        warm_up(batch=False)
        truth: PlantTruth = trial_truth(plant, seed, trial)
        self._plant = plant
        self._truth = truth
        self._dt = float(sample_period_s)
        self._units = units
        self._noise_rng = np.random.default_rng([seed, 1])
        start = np.zeros(N_AXES) if start_mm is None else np.asarray(start_mm, dtype=np.float64)
        self._state = PlantState.at_rest(1, start)
        self._drive_v = np.zeros((1, N_AXES))
        self._syncs = 0
        self._records: deque[SyncRecord] = deque(maxlen=SYNC_RECORDS)
        self._steps = 0  # plant steps so far: plant time is steps × period
        self._plant_wall_at = 0.0  # the wall-clock time [s] the plant's state is at
        self._free_running = False  # the watchdog is stepping the plant (no SYNC for a while)
        self.last_sync_at = 0.0  # bus time stamp [s] of the last SYNC received
        self._master_heartbeat_at: dict[int, float] = {}  # producer node id -> its last heartbeat's time stamp [s]
        self._late_delay_s = 0.91 * self._dt if late_delay_s is None else late_delay_s
        self._lock = threading.Lock()  # between inject() (loop thread) and the SYNC handler (bus thread)
        self._packers: dict[tuple[int, int], struct.Struct] = {}
        self.network = canopen.Network()
        self.network.connect(interface=interface, channel=channel, receive_own_messages=False)
        self.drives: list[Drive] = []
        for axis, node_id in enumerate(node_ids):
            node = canopen.LocalNode(node_id, str(eds_path))
            self.network.add_node(node)
            drive = Drive(
                axis,
                node_id,
                node,
                refuse_mode=axis in refuse_mode_axes,
                refuse_abort_option=axis in refuse_abort_option_axes,
            )
            drive.abort_option = od_value(drive, 0x6007, 0)
            drive.quick_stop_mm_s2 = od_value(drive, 0x6085, 0) / units.velocity_units_per_mm_s
            node.add_write_callback(self._on_write_for(drive))
            node.add_read_callback(self._on_read_for(drive))
            self.drives.append(drive)
            self._store(drive, 0x6041, 0, cia402.STATUSWORD_OF[drive.state])
            self._store(drive, 0x60FD, 0, 0)  # digital inputs: nothing wired until set_digital_inputs
        self.network.subscribe(SYNC_COB_ID, self._on_sync)
        self._stop = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="arcsync-drive-watchdog", daemon=True)
        self._watchdog.start()
        # After each node's own NMT handler (subscribed first, so it runs first): act on the new state.
        self.network.subscribe(0, self._on_nmt)
        for drive in self.drives:
            self._boot(drive)

    # ---- NMT and object dictionary ----------------------------------------------------
    def _boot(self, drive: Drive) -> None:
        """Boot-up message, then PRE-OPERATIONAL (a LocalNode starts in INITIALISING and stays there)."""
        node = drive.node
        self.network.send_message(0x700 + drive.node_id, bytes([0]))
        node.nmt.send_command(0x80)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        for drive in self.drives:
            if drive.silent:
                continue
            state = drive.node.nmt._state
            if state == NMT_STATE_INITIALISING:
                self._boot(drive)  # reset node / communication: boot again
            elif state == NMT_STATE_OPERATIONAL:
                self._read_mappings(drive)
            else:
                drive.rpdos, drive.tpdos = [], []

    def _on_write_for(self, drive: Drive) -> Any:
        def on_write(index: int, subindex: int, od: Any, data: bytes) -> None:
            # Called before the data store updates: act on the written value itself.
            if index == 0x1016 and subindex == 1:
                with self._lock:
                    self._consume(drive, struct.unpack("<I", data)[0])
            elif index == 0x6007 and not drive.refuse_abort_option:
                drive.abort_option = struct.unpack("<h", data)[0]
            elif index == 0x6085:
                drive.quick_stop_mm_s2 = struct.unpack("<I", data)[0] / self._units.velocity_units_per_mm_s
            elif index == 0x6060:
                mode = struct.unpack("<b", data)[0]
                if not drive.refuse_mode and mode == cia402.MODE_CYCLIC_SYNC_TORQUE:
                    drive.mode_display = mode
                    # The display must read back the new mode once this write returns.
                    drive.node.data_store.setdefault(0x6061, {})[0] = struct.pack("<b", mode)

        return on_write

    def _on_read_for(self, drive: Drive) -> Any:
        def on_read(index: int, subindex: int, od: Any) -> int | None:
            # A drive that refuses the abort option reads back the one it keeps.
            return drive.abort_option if index == 0x6007 and drive.refuse_abort_option else None

        return on_read

    def _consume(self, drive: Drive, entry: int) -> None:
        """0x1016 sub 1 written: watch node ``entry`` bits 16-23 for ``entry`` bits 0-15 ms (0: stop)."""
        node, time_ms = (entry >> 16) & 0xFF, entry & 0xFFFF
        drive.consumer_node = node if time_ms and 1 <= node <= 127 else 0
        drive.consumer_s = time_ms / 1000 if drive.consumer_node else 0.0
        drive.heartbeat_armed = False  # armed by the producer's next heartbeat (CiA 301)
        if drive.consumer_node and drive.consumer_node not in self._master_heartbeat_at:
            self._master_heartbeat_at[drive.consumer_node] = 0.0
            self.network.subscribe(0x700 + drive.consumer_node, self._on_master_heartbeat)

    def _on_master_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        node = can_id - 0x700
        self._master_heartbeat_at[node] = timestamp
        for drive in self.drives:
            if drive.consumer_node == node:
                drive.heartbeat_armed = True

    def _store(self, drive: Drive, index: int, subindex: int, value: int) -> None:
        """Write a value into the drive's object dictionary without running write callbacks."""
        packer = self._packers.get((index, subindex))
        if packer is None:  # once per object: this runs several times per drive every SYNC
            packer = self._packers[(index, subindex)] = struct.Struct(
                "<" + type_code(od_variable(drive.node, index, subindex))
            )
        drive.node.data_store.setdefault(index, {})[subindex] = packer.pack(value)

    def _read_mappings(self, drive: Drive) -> None:
        for pdo in drive.rpdos:
            self.network.unsubscribe(pdo.cob_id)
        rpdos = [read_mapping(drive, 0x1400 + n, 0x1600 + n) for n in range(2)]
        tpdos = [read_mapping(drive, 0x1800 + n, 0x1A00 + n) for n in range(2)]
        drive.rpdos = [p for p in rpdos if p is not None and p.objects]
        drive.tpdos = [p for p in tpdos if p is not None and p.objects]
        for pdo in drive.rpdos:
            self.network.subscribe(pdo.cob_id, self._on_rpdo_for(drive, pdo))

    # ---- the cycle ----------------------------------------------------------------------
    def _on_rpdo_for(self, drive: Drive, pdo: PdoMap) -> Any:
        def on_rpdo(can_id: int, data: bytearray, timestamp: float) -> None:
            if drive.silent or drive.node.nmt._state != NMT_STATE_OPERATIONAL:
                return
            if len(data) != pdo.layout.size:
                return  # a real drive raises EMCY 0x8210; the master always sends the mapped length
            for index, value in zip(pdo.objects, pdo.layout.unpack(bytes(data)), strict=True):
                if index == 0x6040:
                    drive.pending_controlword = value
                elif index == 0x6071:
                    drive.pending_torque = value
                    drive.pending_at = timestamp

        return on_rpdo

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self._cycle(timestamp)

    def _step_plant(self) -> None:
        """Advance the plant one period with the DAC output latched in ``_drive_v``."""
        self._state = plant_step(self._plant, self._truth, self._state, self._drive_v, self._steps * self._dt, self._dt)
        self._steps += 1

    def _cycle(self, sync_at: float) -> None:
        """One SYNC: advance the plant, apply faults and latched RPDOs, send EMCYs and TPDOs."""
        self.last_sync_at = sync_at
        if self._free_running:
            # The watchdog ran the plant while the SYNC was missing: bring it up to this SYNC's time.
            self._free_run(sync_at)
            self._free_running = False
        elif self._syncs > 0:
            self._step_plant()
        self._plant_wall_at = sync_at
        self._syncs += 1
        true_mm = self._state.position_mm[0]
        measured_mm = encoder_read(self._plant, self._state.position_mm, self._noise_rng)[0]
        velocity_mm_s = self._state.velocity_mm_s[0]
        units = self._units
        drive_v = np.zeros((1, N_AXES))
        late: list[Drive] = []
        for drive in self.drives:
            if drive.silent:
                continue
            operational = drive.node.nmt._state == NMT_STATE_OPERATIONAL
            if drive.fault_pending is not None:
                code, drive.fault_pending = drive.fault_pending, None
                drive.state = DriveState.FAULT
                drive.error_code = code
                self._store(drive, 0x603F, 0, code)
                self._store(drive, 0x1001, 0, 0x01)
                drive.node.emcy.send(code, 0x01)
            elif operational:
                before = drive.state
                drive.previous_controlword, drive.controlword = drive.controlword, drive.pending_controlword
                if drive.ramp is not None:
                    # A lost-master quick stop runs to rest; only disable voltage ends it early (CiA 402, 12).
                    if not drive.controlword & 0x02:
                        self._end_ramp(drive, sync_at, DriveState.SWITCH_ON_DISABLED)
                else:
                    drive.state = cia402.next_state(drive.state, drive.controlword, drive.previous_controlword)
                if before is DriveState.FAULT and drive.state is not DriveState.FAULT:
                    drive.error_code = 0
                    self._store(drive, 0x603F, 0, 0)
                    self._store(drive, 0x1001, 0, 0)
                    drive.node.emcy.reset()
                self._store(drive, 0x6040, 0, drive.controlword)
                self._store(drive, 0x6071, 0, drive.pending_torque)
            torque = 0
            if drive.state is DriveState.OPERATION_ENABLED and drive.mode_display == cia402.MODE_CYCLIC_SYNC_TORQUE:
                max_torque = od_value(drive, 0x6072, 0)
                torque = max(-max_torque, min(max_torque, drive.pending_torque))
            elif drive.ramp is not None:
                torque = self._ramp_torque(drive, float(velocity_mm_s[drive.axis]), sync_at)
            drive.torque_per_mille = torque
            drive_v[0, drive.axis] = torque / units.torque_per_mille_per_v
            self._store(drive, 0x6041, 0, cia402.STATUSWORD_OF.get(drive.state, 0))
            counts = round(float(measured_mm[drive.axis]) * units.counts_per_mm)
            self._store(drive, 0x6064, 0, counts)
            self._store(drive, 0x606C, 0, round(float(velocity_mm_s[drive.axis]) * units.velocity_units_per_mm_s))
            self._store(drive, 0x6077, 0, torque)
            if not operational:
                continue
            if drive.late_cycles > 0:
                drive.late_cycles -= 1
                late.append(drive)
            else:
                self._send_tpdos(drive)
        self._drive_v = dac_output(self._plant, drive_v)
        d0, d1, d2 = self.drives
        self._records.append(
            SyncRecord(
                self._syncs,
                sync_at,
                (float(true_mm[0]), float(true_mm[1]), float(true_mm[2])),
                (d0.torque_per_mille, d1.torque_per_mille, d2.torque_per_mille),
                (d0.pending_at, d1.pending_at, d2.pending_at),
            )
        )
        if late:
            # Held back past the master's deadline, as a drive whose firmware overran would.  Sent
            # from a timer, not by sleeping here: this thread must take the next SYNC on time.
            delay_s = max(0.0, sync_at + self._late_delay_s - time.time())
            timer = threading.Timer(delay_s, self._send_late, (late,))
            timer.daemon = True
            timer.start()

    # ---- the lost master -----------------------------------------------------------------
    def _watch(self) -> None:
        """The watchdog thread: the master's heartbeat and SYNC, and the plant while the SYNC is missing."""
        while not self._stop.wait(WATCH_PERIOD_S):
            with self._lock:
                now = time.time()
                self._check_master(now)
                if self._free_running:
                    self._free_run(now)

    def _check_master(self, now: float) -> None:
        for drive in self.drives:
            if (
                drive.silent
                or not drive.consumer_s
                or drive.node.nmt._state not in (NMT_STATE_PRE_OPERATIONAL, NMT_STATE_OPERATIONAL)
            ):
                continue
            heartbeat_at = self._master_heartbeat_at.get(drive.consumer_node, 0.0)
            heartbeat_due = heartbeat_at + drive.consumer_s if drive.heartbeat_armed else math.inf
            sync_due = self.last_sync_at + drive.consumer_s if drive.state is DriveState.OPERATION_ENABLED else math.inf
            if min(heartbeat_due, sync_due) >= now:
                continue
            # Both may have run out since the last look: the one that ran out first is the cause.
            if heartbeat_due <= sync_due:
                drive.heartbeat_armed = False  # one event per loss; the next heartbeat re-arms the watch
                self._lose_master(drive, "heartbeat", heartbeat_at, now)
            else:
                self._lose_master(drive, "sync", self.last_sync_at, now)

    def _lose_master(self, drive: Drive, cause: Literal["heartbeat", "sync"], last_frame_at: float, now: float) -> None:
        """EMCY, then the 0x6007 action if the drive was in operation enabled."""
        if self._free_running or now - self.last_sync_at > FREE_RUN_AFTER_PERIODS * self._dt:
            self._free_running = True
            self._free_run(now)  # what the axes did on their held torques since the last SYNC
        code = cia402.EMCY_HEARTBEAT if cause == "heartbeat" else cia402.EMCY_SYNC_LOST
        velocity = float(self._state.velocity_mm_s[0, drive.axis])
        event = LostMasterEvent(cause, last_frame_at, now, code, drive.state, drive.abort_option, velocity)
        drive.lost_master.append(event)
        self._store(drive, 0x603F, 0, code)
        self._store(drive, 0x1001, 0, cia402.EMCY_REGISTER_COMMUNICATION)
        drive.node.emcy.send(code, cia402.EMCY_REGISTER_COMMUNICATION)
        log.warning(
            "node %d: no %s from the master for %.0f ms: EMCY 0x%04X, abort option %d",
            drive.node_id,
            cause,
            1e3 * (now - last_frame_at),
            code,
            drive.abort_option,
        )
        if drive.state is not DriveState.OPERATION_ENABLED or drive.abort_option == cia402.ABORT_NO_ACTION:
            return
        if drive.abort_option == cia402.ABORT_QUICK_STOP:
            drive.state = DriveState.QUICK_STOP_ACTIVE
            drive.ramp = Ramp(velocity, drive.quick_stop_mm_s2, event)
            self._store(drive, 0x6041, 0, cia402.STATUSWORD_OF[drive.state])
        else:  # fault, or disable voltage (and, as a drive would, any option it does not know)
            drive.state = (
                DriveState.FAULT if drive.abort_option == cia402.ABORT_FAULT else DriveState.SWITCH_ON_DISABLED
            )
            if drive.state is DriveState.FAULT:
                drive.error_code = code
            self._finish(drive, event, now)

    def _ramp_torque(self, drive: Drive, velocity_mm_s: float, at: float) -> int:
        """One period of the quick stop: the ramp steps toward 0, the velocity loop follows it [‰]."""
        ramp = drive.ramp
        assert ramp is not None
        step = ramp.decel_mm_s2 * self._dt
        ramp.velocity_mm_s = math.copysign(max(0.0, abs(ramp.velocity_mm_s) - step), ramp.velocity_mm_s)
        if ramp.velocity_mm_s == 0.0:
            ramp.at_zero_since = at if ramp.at_zero_since is None else ramp.at_zero_since
            if abs(velocity_mm_s) < STANDSTILL_MM_S or at - ramp.at_zero_since > QUICK_STOP_SETTLE_S:
                self._end_ramp(drive, at, DriveState.SWITCH_ON_DISABLED)
                return 0
        max_torque = od_value(drive, 0x6072, 0)
        command_v = QUICK_STOP_GAIN_V_S_MM * (ramp.velocity_mm_s - velocity_mm_s)
        return max(-max_torque, min(max_torque, round(command_v * self._units.torque_per_mille_per_v)))

    def _end_ramp(self, drive: Drive, at: float, state: DriveState) -> None:
        assert drive.ramp is not None
        event = drive.ramp.event
        drive.ramp = None
        drive.state = state
        self._finish(drive, event, at)

    def _finish(self, drive: Drive, event: LostMasterEvent, at: float) -> None:
        event.stopped_at, event.state_after = at, drive.state
        drive.torque_per_mille = 0
        self._drive_v[0, drive.axis] = 0.0
        self._store(drive, 0x6041, 0, cia402.STATUSWORD_OF.get(drive.state, 0))

    def _free_run(self, now: float) -> None:
        """Step the plant on the wall clock up to ``now``: held torques, ramps recomputed every period."""
        units = self._units
        while self._plant_wall_at + self._dt <= now:
            self._plant_wall_at += self._dt
            for drive in self.drives:
                if drive.ramp is not None:
                    velocity = float(self._state.velocity_mm_s[0, drive.axis])
                    drive.torque_per_mille = self._ramp_torque(drive, velocity, self._plant_wall_at)
                    self._drive_v[0, drive.axis] = drive.torque_per_mille / units.torque_per_mille_per_v
            self._drive_v = dac_output(self._plant, self._drive_v)
            self._step_plant()

    def sync_records(self) -> list[SyncRecord]:
        """The drives' records of the last SYNC_RECORDS SYNCs, oldest first."""
        with self._lock:
            return list(self._records)

    def lost_master_events(self, axis: int) -> list[LostMasterEvent]:
        """Every lost-master event of ``axis``'s drive so far, oldest first (copies)."""
        with self._lock:
            return [replace(e) for e in self.drives[axis].lost_master]

    def _send_late(self, drives: list[Drive]) -> None:
        for drive in drives:
            self._send_tpdos(drive)

    def _send_tpdos(self, drive: Drive) -> None:
        store = drive.node.data_store
        for pdo in drive.tpdos:
            if pdo.transmission_type > 240:
                continue  # event-driven PDOs are not part of the cycle
            payload = b"".join(store[index][0] for index in pdo.objects)
            self.network.send_message(pdo.cob_id, payload)

    # ---- faults and inspection ----------------------------------------------------------
    def inject(self, kind: str, axis: int | None = None, *, emcy_code: int | None = None, cycles: int = 1) -> None:
        """Start a fault on ``axis``'s drive (default 0); see the module docstring for the kinds."""
        if kind not in EMULATOR_FAULT_KINDS:
            raise ParameterError(f"fault.kind: {kind!r} must be one of {', '.join(EMULATOR_FAULT_KINDS)}")
        axis = 0 if axis is None else axis
        if not 0 <= axis < N_AXES:
            raise ParameterError(f"fault.axis: {axis} must be in [0, {N_AXES - 1}]")
        code = DEFAULT_EMCY_CODE if emcy_code is None else emcy_code
        if not 0x1000 <= code <= 0xFFFF:
            raise ParameterError(f"fault.emcy_code: 0x{code:X} must be in [0x1000, 0xFFFF] (an error, not a reset)")
        if not 1 <= cycles <= 100_000:
            raise ParameterError(f"fault.cycles: {cycles} must be in [1, 100000]")
        drive = self.drives[axis]
        with self._lock:
            if kind == "drive_fault":
                drive.fault_pending = code
            elif kind == "late_tpdo":
                drive.late_cycles = cycles
            elif kind == "heartbeat_loss":
                drive.node.nmt.stop_heartbeat()
            else:
                drive.silent = True
                drive.node.nmt.stop_heartbeat()
                drive.node.remove_network()  # no more SDO or NMT answers
                for pdo in drive.rpdos:
                    self.network.unsubscribe(pdo.cob_id)

    def set_digital_inputs(self, axis: int, value: int) -> None:
        """Set ``axis``'s drive's digital inputs 0x60FD (UNSIGNED32), as its input terminals would;
        mapped into a TPDO, they go out from the next SYNC."""
        if not 0 <= value <= 0xFFFF_FFFF:
            raise ParameterError(f"digital_inputs: 0x{value:X} must fit 32 bits")
        with self._lock:
            self._store(self.drives[axis], 0x60FD, 0, value)

    def digital_inputs(self, axis: int) -> int:
        """``axis``'s drive's digital inputs 0x60FD as they are now."""
        return od_value(self.drives[axis], 0x60FD, 0)

    def drive_state(self, axis: int) -> DriveState:
        """The CiA 402 state of ``axis``'s drive."""
        return self.drives[axis].state

    def nmt_state(self, axis: int) -> str:
        return str(self.drives[axis].node.nmt.state)

    @property
    def true_position_mm(self) -> FloatArray:
        """The plant's true position [mm], shape (3,) (a copy)."""
        out: FloatArray = self._state.position_mm[0].copy()
        return out

    @property
    def true_velocity_mm_s(self) -> FloatArray:
        """The plant's true velocity [mm/s], shape (3,) (a copy)."""
        out: FloatArray = self._state.velocity_mm_s[0].copy()
        return out

    @property
    def truth(self) -> PlantTruth:
        return self._truth

    @property
    def syncs(self) -> int:
        """SYNCs processed so far."""
        return self._syncs

    def close(self) -> None:
        """Stop the watchdog and the heartbeats and leave the bus."""
        self._stop.set()
        self._watchdog.join(timeout=1.0)
        for drive in self.drives:
            drive.node.nmt.stop_heartbeat()
        self.network.disconnect()
