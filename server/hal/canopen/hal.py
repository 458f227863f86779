"""The real HAL: three CiA 402 servo drives in cyclic synchronous torque mode over CANopen.

Bring-up (:meth:`CanopenHal.start`, before the loop runs): the bus-load check, the master's own
heartbeat (:mod:`~server.hal.canopen.heartbeat`), then per node the SDO configuration and its
read-back (:mod:`~server.hal.canopen.bringup`), NMT OPERATIONAL and the first heartbeat.  Any
failure raises :class:`CanopenStartupError` and leaves every drive as it was (switch on
disabled): nothing is ever enabled by a failed start.

The cycle, with no SDO in it (a round trip is ~0.2 ms):

- ``read``: send SYNC, wait until every drive's two TPDOs are in (position and velocity;
  statusword) or the per-cycle deadline (``tpdo_deadline_fraction`` × period after SYNC) passes.
  A late cycle is counted; its missing axes reuse their last position advanced by the drive's
  last reported velocity over one period (a held position would read as a sudden stop to the
  velocity observer).  A drive whose TPDOs miss ``late_tpdo_cycles_to_fault`` cycles in a row is
  a HalFault naming that drive: the runs are counted per drive, so a stall of this host that makes
  every drive late in one cycle neither lengthens another drive's run nor takes the blame for it.
  Then the EMCY queue (decoded into the fault's message; a drive's heartbeat or SYNC EMCY is
  ``drive_quick_stop``: it lost this master), the statuswords (a drive that faulted, quick-stops or
  left operation enabled) and the heartbeat watchdog (2 producer periods without one, or a node
  reporting an NMT state other than OPERATIONAL) are checked: each a HalFault.
- ``write``: one RPDO per drive, controlword and target torque packed with ``struct``.  The
  RPDOs are synchronous: a drive applies them at the next SYNC, so a command acts one period
  later than on the sim HAL.  :attr:`CanopenHal.command_lag_cycles` says so, and the machine
  compensates (it predicts the measurement and the reference one period ahead).

``enable``/``disable``/``reset`` run a few SYNC exchanges of their own, one per period, stepping
the CiA 402 state machine (switch on disabled → ready → switched on → operation enabled, back to
switched on, fault reset).  ``disable`` never raises.

Units: positions mm, velocities mm/s, commands V as on the sim HAL; :class:`DriveUnits` converts.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections import deque
from typing import Any

import canopen
import numpy as np

from arcsync_core.errors import ParameterError
from arcsync_core.plant import N_AXES, FloatArray
from server.hal.base import HalBase, HalFault, HalInfo, HalState
from server.hal.canopen import cia402
from server.hal.canopen.bringup import configure_node
from server.hal.canopen.cia402 import DriveState
from server.hal.canopen.drive_emulator import DriveEmulator
from server.hal.canopen.faults import drive_state_fault, emcy_fault, heartbeat_fault, late_tpdo_fault
from server.hal.canopen.heartbeat import HeartbeatProducer
from server.hal.canopen.layout import (
    HEARTBEAT_TIMEOUT_PERIODS,
    RPDO1,
    SYNC_COB_ID,
    TPDO1,
    TPDO2,
    TPDO2_INPUTS,
    CanopenSettings,
    CanopenStartupError,
    check_bus_load,
    cycle_frame_bytes,
)

__all__ = [
    "CanopenHal",
    "CanopenSettings",
    "CanopenStartupError",
    "EmulatedCanopenHal",
    "check_bus_load",
    "cycle_frame_bytes",
]

log = logging.getLogger("arcsync.canopen")


class CanopenHal(HalBase):
    """Three CiA 402 drives behind the :class:`server.hal.base.Hal` interface; see the module docstring.

    Construct, then :meth:`start` (bring-up); the HAL starts DISABLED.  ``command_lag_cycles`` is 1.
    """

    command_lag_cycles = 1
    reports_emcy = True

    def __init__(self, settings: CanopenSettings) -> None:
        self.settings = settings
        self._dt = settings.sample_period_s
        self._deadline_s = settings.tpdo_deadline_fraction * self._dt
        ids = settings.node_ids
        self._ids = ids
        self._axis_of_cob: dict[int, tuple[int, int]] = {}
        for axis, node_id in enumerate(ids):
            self._axis_of_cob[0x180 + node_id] = (axis, 0)
            self._axis_of_cob[0x280 + node_id] = (axis, 1)
        self._expected = 2 * N_AXES
        # Written by the bus thread, read by the loop after the event: one slot per frame.
        self._frames: list[bytes | None] = [None] * self._expected
        self._got = 0
        self._complete = threading.Event()
        self._emcy: deque[tuple[int, int, int]] = deque()  # (axis, code, register)
        self._heartbeat_at = np.zeros(N_AXES)
        self._heartbeat_state = np.full(N_AXES, -1)
        self._position_mm = np.zeros(N_AXES)
        self._velocity_mm_s = np.zeros(N_AXES)
        self._drive_states = [DriveState.UNKNOWN] * N_AXES
        self._tpdo2 = TPDO2 if settings.estop_input_bit is None else TPDO2_INPUTS
        self._digital_inputs = [0] * N_AXES  # 0x60FD per axis: read over SDO at bring-up, then from TPDO2
        self._controlword = [cia402.CW_DISABLE_VOLTAGE] * N_AXES
        self._enabled = False
        self._fault: HalFault | None = None
        self._late_run = [0] * N_AXES  # per axis: the cycles in a row its TPDOs missed
        self._sync_sent_at = 0.0  # wall clock [s] of the last SYNC, to tell late frames from current ones
        self._missing: list[int] = []  # the axes whose TPDOs the last exchange missed
        self._target: DriveState | None = None  # where enable/disable/reset are stepping the drives
        self._resetting = False
        self.last_emcy: str | None = None
        self.counters: FloatArray = np.zeros(3 + N_AXES)
        """[cycles, late cycles, longest run of late cycles, heartbeat age per axis [s]] (for the status block)."""
        self.network: canopen.Network | None = None
        self._heartbeat: HeartbeatProducer | None = None
        self._silent = False  # silence(): no SYNC, RPDO or heartbeat until resume()
        self.silenced_at: float | None = None
        """``time.time()`` [s] when :meth:`silence` was last called."""
        self._last_sync_s = 0.0  # perf_counter of the last SYNC sent, to report a stalled master
        self._closed = False
        self._torque_scale = settings.units.torque_per_mille_per_v
        self._counts_per_mm = settings.units.counts_per_mm
        self._velocity_scale = settings.units.velocity_units_per_mm_s

    # ---- bring-up -----------------------------------------------------------------------
    def start(self) -> None:
        """Check the bus load, bring every drive up; :class:`CanopenStartupError` on any failure."""
        s = self.settings
        check_bus_load(s)
        if not s.eds_path.is_file():
            raise CanopenStartupError(f"hal.canopen.eds_file: {s.eds_path} does not exist (the drives' EDS is needed)")
        network = canopen.Network()
        try:
            network.connect(
                interface=s.interface, channel=s.channel, bitrate=s.bitrate_bit_s, receive_own_messages=False
            )
        except Exception as exc:  # python-can raises many kinds (CanError, OSError, ImportError)
            raise CanopenStartupError(f"hal.canopen: cannot open {s.interface} channel {s.channel!r}: {exc}") from None
        self.network = network
        try:
            # Beating before any drive is told to watch for it (0x1016), so that none misses it.
            self._heartbeat = HeartbeatProducer(network, s.master_node_id, s.master_heartbeat_s)
            self._heartbeat.start()
            for axis, node_id in enumerate(self._ids):
                self._bring_up(axis, node_id)
            for cob_id in self._axis_of_cob:
                network.subscribe(cob_id, self._on_tpdo)
            for node_id in self._ids:
                network.subscribe(0x700 + node_id, self._on_heartbeat)
                network.subscribe(0x080 + node_id, self._on_emcy)
            for node_id in self._ids:
                network[node_id].nmt.send_command(0x01)  # OPERATIONAL, one node at a time
            self._wait_first_heartbeats()
            # A few exchanges, not one: on a busy host a single cycle can be late without a fault.
            self._exchange_until(lambda: not self._missing, cycles=10)
            missing = self._missing
            if missing:
                raise CanopenStartupError(
                    f"axis {missing[0]} (node {self._ids[missing[0]]}): no TPDO after SYNC in "
                    "OPERATIONAL: check the PDO configuration"
                )
        except (CanopenStartupError, HalFault) as exc:
            self._abandon()
            raise CanopenStartupError(str(exc)) from None
        except Exception as exc:
            self._abandon()
            raise CanopenStartupError(f"hal.canopen: bring-up failed: {type(exc).__name__}: {exc}") from None

    def _abandon(self) -> None:
        if self.network is not None:
            for node_id in self._ids:
                if node_id in self.network:
                    self.network[node_id].nmt.send_command(0x80)  # stop PDO traffic: back to PRE-OPERATIONAL
            if self._heartbeat is not None:
                self._heartbeat.stop()  # the drives will report this master lost: it is
                self._heartbeat = None
            self.network.disconnect()
            self.network = None

    def _bring_up(self, axis: int, node_id: int) -> None:
        assert self.network is not None
        state, inputs = configure_node(self.network, self.settings, axis, node_id)
        self._drive_states[axis] = state
        if inputs is not None:
            self._digital_inputs[axis] = inputs

    def _wait_first_heartbeats(self) -> None:
        deadline = time.monotonic() + 2.5 * self.settings.heartbeat_period_s + 0.1
        while time.monotonic() < deadline:
            if np.all(self._heartbeat_state == 5):
                return
            time.sleep(0.005)
        for axis in range(N_AXES):
            if self._heartbeat_state[axis] != 5:
                state = int(self._heartbeat_state[axis])
                seen = "no heartbeat" if state < 0 else f"heartbeat state {state}, not OPERATIONAL (5)"
                raise CanopenStartupError(
                    f"axis {axis} (node {self._ids[axis]}): {seen} within "
                    f"{2.5 * self.settings.heartbeat_period_s:g} s of NMT start"
                )

    # ---- bus callbacks (python-can's notifier thread) -----------------------------------
    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        age_s = timestamp - self._sync_sent_at
        if abs(age_s) < 1.0 and not 0.0 <= age_s <= self._deadline_s:
            # Stamped before this cycle's SYNC (a late answer to an earlier one) or after this
            # cycle's deadline (too late to use): not this cycle's data.  Only checked where the
            # interface stamps frames on the wall clock, as virtual and socketcan do.
            return
        axis, which = self._axis_of_cob[can_id]
        slot = 2 * axis + which
        if self._frames[slot] is None:
            self._frames[slot] = bytes(data)
            self._got += 1
            if self._got == self._expected:
                self._complete.set()

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        axis = self._ids.index(can_id - 0x700)
        self._heartbeat_at[axis] = time.monotonic()
        self._heartbeat_state[axis] = data[0] & 0x7F if data else -1

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 3:
            return
        code, register = struct.unpack_from("<HB", data)
        if code & 0xFF00 == 0:
            return  # error reset: the statusword tells when the fault has cleared
        self._emcy.append((self._ids.index(can_id - 0x80), code, register))

    # ---- the exchange -------------------------------------------------------------------
    def _sync_and_wait(self) -> list[int]:
        """SYNC, then wait for the TPDOs until the deadline; the axes whose frames are missing."""
        assert self.network is not None
        self._frames = [None] * self._expected
        self._got = 0
        self._complete.clear()
        if self._silent:
            self._missing = list(range(N_AXES))
            return self._missing
        t_sync = time.perf_counter()
        self._last_sync_s = t_sync
        self._sync_sent_at = time.time()
        self.network.send_message(SYNC_COB_ID, b"")
        self._complete.wait(max(0.0, t_sync + self._deadline_s - time.perf_counter()))
        frames = self._frames
        missing: list[int] = []
        self._missing = missing
        for axis in range(N_AXES):
            f1, f2 = frames[2 * axis], frames[2 * axis + 1]
            if f1 is not None:
                counts, velocity = TPDO1.unpack(f1)
                self._position_mm[axis] = counts / self._counts_per_mm
                self._velocity_mm_s[axis] = velocity / self._velocity_scale
            if f2 is not None:
                fields = self._tpdo2.unpack(f2)
                self._drive_states[axis] = cia402.decode_state(fields[0])
                if len(fields) > 1:
                    self._digital_inputs[axis] = fields[1]
            if f1 is None or f2 is None:
                missing.append(axis)
                if f1 is None:
                    self._position_mm[axis] += self._velocity_mm_s[axis] * self._dt
        return missing

    def _send_rpdos(self, torque_per_mille: list[int]) -> None:
        assert self.network is not None
        if self._silent:
            return
        for axis, node_id in enumerate(self._ids):
            self.network.send_message(0x200 + node_id, RPDO1.pack(self._controlword[axis], torque_per_mille[axis]))

    def _exchange_until(self, done: Any, cycles: int) -> bool:
        """Run up to ``cycles`` SYNC exchanges one period apart with zero torque, stepping the
        controlwords already set; True as soon as ``done()`` holds after an exchange."""
        for _ in range(cycles):
            t0 = time.perf_counter()
            self._sync_and_wait()
            if done():
                return True
            self._step_controlwords()
            self._send_rpdos([0] * N_AXES)
            rest = self._dt - (time.perf_counter() - t0)
            if rest > 0:
                time.sleep(rest)
        return False

    def _step_controlwords(self) -> None:
        target = self._target
        for axis, state in enumerate(self._drive_states):
            if target is None:
                continue
            if state is DriveState.FAULT and not self._resetting:
                self._controlword[axis] = cia402.CW_DISABLE_VOLTAGE
            elif state is DriveState.FAULT:
                # Fault reset acts on a rising edge of bit 7: send a word without it first.
                previous = self._controlword[axis]
                self._controlword[axis] = (
                    cia402.CW_DISABLE_VOLTAGE if previous & cia402.CW_FAULT_RESET else cia402.CW_FAULT_RESET
                )
            elif state is not target:
                self._controlword[axis] = cia402.controlword_toward(state, target)

    def _drive_to(self, target: DriveState, *, resetting: bool = False, settle_faulted: bool = False) -> list[int]:
        """Step every drive toward ``target``; the axes not there when the time is up.

        ``settle_faulted``: stop waiting for drives in fault and for nodes that do not answer (disable
        cannot bring them anywhere, and must not hold the loop for the whole timeout).
        """
        self._target, self._resetting = target, resetting
        cycles = max(5, math.ceil(self.settings.state_change_timeout_s / self._dt))
        faulted = (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)
        silent = [0] * N_AXES  # exchanges in a row each node missed: 3 and it is taken as gone

        def arrived() -> bool:
            for a in range(N_AXES):
                silent[a] = silent[a] + 1 if a in self._missing else 0
            return all(
                s is target or (settle_faulted and (silent[a] >= 3 or s in faulted))
                for a, s in enumerate(self._drive_states)
            )

        try:
            self._exchange_until(arrived, cycles)
        finally:
            self._target, self._resetting = None, False
        # Hold the words that keep each drive where it is now.
        for axis, state in enumerate(self._drive_states):
            if state is target:
                self._controlword[axis] = {
                    DriveState.OPERATION_ENABLED: cia402.CW_ENABLE_OPERATION,
                    DriveState.SWITCHED_ON: cia402.CW_SWITCH_ON,
                }.get(target, cia402.CW_DISABLE_VOLTAGE)
        return [a for a, s in enumerate(self._drive_states) if s is not target]

    # ---- Hal interface -------------------------------------------------------------------
    @property
    def info(self) -> HalInfo:
        s = self.settings
        load = s.bus_load()
        return HalInfo(
            "canopen",
            f"{N_AXES} CiA 402 drives (nodes {', '.join(map(str, s.node_ids))}) on "
            f"{s.interface} {s.channel} at {s.bitrate_bit_s / 1000:g} kbit/s, cyclic synchronous "
            f"torque, SYNC every {self._dt * 1e3:g} ms, bus load {100 * load.load:.1f} %",
        )

    @property
    def state(self) -> HalState:
        if self._fault is not None:
            return HalState.FAULT
        return HalState.ENABLED if self._enabled else HalState.DISABLED

    @property
    def drive_states(self) -> tuple[DriveState, ...]:
        """Each drive's CiA 402 state as its last statusword reported it."""
        return tuple(self._drive_states)

    @property
    def last_sync_sent_at(self) -> float:
        """``time.time()`` [s] just before the last SYNC went out (its bus time stamp is no earlier)."""
        return self._sync_sent_at

    @property
    def velocity_mm_s(self) -> FloatArray:
        """The drives' own velocity actual values [mm/s], shape (3,) (a copy)."""
        out: FloatArray = self._velocity_mm_s.copy()
        return out

    def read(self, tick: int) -> FloatArray:
        """SYNC, the TPDOs and every watchdog; positions [mm], shape (3,).  See the module docstring.

        While :meth:`silence` holds, nothing is sent and the last positions are returned."""
        self._check_open()
        if self._silent:
            out: FloatArray = self._position_mm.copy()
            return out
        gap_s = time.perf_counter() - self._last_sync_s
        missing = self._sync_and_wait()
        c = self.counters
        c[0] += 1
        now = time.monotonic()
        c[3:] = now - self._heartbeat_at
        if self._fault is not None:
            out = self._position_mm.copy()
            return out  # latched: the machine knows; keep the positions flowing for the display
        run = self._late_run
        if missing:
            c[1] += 1
            for axis in range(N_AXES):
                run[axis] = run[axis] + 1 if axis in missing else 0
            longest, to_fault = max(run), self.settings.late_tpdo_cycles_to_fault
            c[2] = max(c[2], longest)
            if longest >= to_fault:
                self._latch(late_tpdo_fault(run, to_fault, self._ids, self._deadline_s, tick))
        elif any(run):  # an on-time cycle ends every run; the common cycle does no more than this test
            run[:] = [0] * N_AXES
        if self._emcy:
            axis, code, register = self._emcy.popleft()
            self.last_emcy = f"axis {axis} (node {self._ids[axis]}): {cia402.describe_emcy(code, register)}"
            self._latch(emcy_fault(self.last_emcy, axis, code, gap_s, self.settings))
        # _latch raises: the first fault found, in this order, is the one reported.
        for axis, state in enumerate(self._drive_states):
            if axis in missing:
                continue
            fault = drive_state_fault(axis, self._ids[axis], state, enabled=self._enabled, gap_s=gap_s, s=self.settings)
            if fault is not None:
                self._latch(fault)
        for axis in range(N_AXES):
            age_s = float(c[3 + axis])
            fault = heartbeat_fault(axis, self._ids[axis], age_s, int(self._heartbeat_state[axis]), self.settings)
            if fault is not None:
                self._latch(fault)
        out = self._position_mm.copy()
        return out

    def silence(self, *, heartbeat: bool = True) -> None:
        """A test hook: stop every frame this master sends (SYNC, RPDOs and, with ``heartbeat``, its
        heartbeat) until :meth:`resume`; frames are still received.  ``heartbeat=False`` is a hung
        loop beside a live heartbeat thread.  Not for a running machine: the drives will stop."""
        self._silent = True
        if heartbeat and self._heartbeat is not None:
            self._heartbeat.pause()
        self.silenced_at = time.time()
        log.warning("canopen: master silenced (test): no SYNC, RPDO or heartbeat until resumed")

    def resume(self) -> None:
        """End :meth:`silence`: the heartbeat at once, SYNC and RPDOs from the next read and write."""
        self._silent = False
        if self._heartbeat is not None:
            self._heartbeat.resume()

    def _latch(self, fault: HalFault) -> None:
        if self._fault is None:
            self._fault = fault
            self._enabled = False
            log.error("canopen: %s", fault.message)
        raise fault

    def write(self, tick: int, command_v: FloatArray) -> None:
        """One RPDO per drive: the controlword and the command as target torque [‰]; 0 unless enabled."""
        self._check_open()
        if self._silent:
            return
        command = np.asarray(command_v, dtype=np.float64)
        if command.shape != (N_AXES,) or not np.all(np.isfinite(command)):
            raise ParameterError(f"command_v: {command.tolist()} must be {N_AXES} finite values")
        if self._enabled:
            limit = self.settings.command_limit_v
            torque = [round(max(-limit, min(limit, float(v))) * self._torque_scale) for v in command]
        else:
            torque = [0] * N_AXES
        self._send_rpdos(torque)

    def estop_input(self) -> bool:
        """Whether the e-stop circuit is open at any drive that has it wired (0x60FD's configured bit
        at its e-stop level in the last TPDO2 received; a missed frame keeps the previous value)."""
        bit = self.settings.estop_input_bit
        if bit is None:
            return False
        stop_level = 0 if self.settings.estop_input_normally_closed else 1
        return any((self._digital_inputs[axis] >> bit) & 1 == stop_level for axis in self.settings.estop_input_axes)

    def enable(self) -> None:
        """Step every drive to OPERATION ENABLED (zero torque meanwhile); HalFault if one does not get there."""
        self._check_open()
        if self._fault is not None:
            raise HalFault(self._fault.code, f"{self._fault.message}: reset before enabling", self._fault.axis)
        stuck = self._drive_to(DriveState.OPERATION_ENABLED)
        if stuck:
            self.disable()
            axis = stuck[0]
            raise HalFault(
                "enable_failed",
                f"axis {axis} (node {self._ids[axis]}): still {self._drive_states[axis]} "
                f"after {self.settings.state_change_timeout_s:g} s of enabling",
                axis,
            )
        self._late_run = [0] * N_AXES
        self._enabled = True

    def disable(self) -> None:
        """Zero torque and step the drives to SWITCHED ON (faulted ones stay in fault); never raises."""
        self._enabled = False
        if self.network is None:
            return
        try:
            self._drive_to(DriveState.SWITCHED_ON, settle_faulted=True)
        except Exception:  # disabling must not fail: the drives got zero torque in every exchange
            log.exception("canopen: disable could not confirm every drive switched on")

    def reset(self) -> None:
        """Fault-reset the drives and clear the latched fault; HalFault if a drive or node stays failed."""
        self._check_open()
        self._emcy.clear()
        self._drive_to(DriveState.SWITCHED_ON, resetting=True)
        self._emcy.clear()
        ages = time.monotonic() - self._heartbeat_at
        timeout_s = HEARTBEAT_TIMEOUT_PERIODS * self.settings.heartbeat_period_s
        for axis in range(N_AXES):
            if ages[axis] > timeout_s:
                raise HalFault(
                    "node_lost", f"axis {axis} (node {self._ids[axis]}): still no heartbeat ({ages[axis]:.2f} s)", axis
                )
            if self._drive_states[axis] is not DriveState.SWITCHED_ON:
                raise HalFault(
                    "drive_fault",
                    f"axis {axis} (node {self._ids[axis]}): still {self._drive_states[axis]} after fault reset",
                    axis,
                )
        self._fault = None
        self._late_run = [0] * N_AXES
        self.last_emcy = None

    def close(self) -> None:
        """Disable, send the nodes back to PRE-OPERATIONAL and leave the bus; idempotent."""
        if self._closed:
            return
        self.disable()
        self._closed = True
        self._abandon()

    def _check_open(self) -> None:
        if self._closed or self.network is None:
            raise HalFault("closed", "the CANopen HAL is closed or was never started")


class EmulatedCanopenHal(CanopenHal):
    """A :class:`CanopenHal` whose drives are a :class:`DriveEmulator` in this process, with fault injection."""

    can_inject = True
    inject_options = frozenset({"emcy_code", "cycles"})

    def __init__(self, settings: CanopenSettings, emulator: DriveEmulator) -> None:
        super().__init__(settings)
        self.emulator = emulator
        if settings.estop_input_bit is not None:
            for axis in settings.estop_input_axes:  # the circuit is wired and closed: healthy
                self.set_estop_circuit(False, axis)
        self._silence_due: float | None = None  # monotonic [s] when the configured silence begins
        self._silence_done = False

    def enable(self) -> None:
        super().enable()
        after = self.settings.silence_after_enable_s
        if after is not None and not self._silence_done and self._silence_due is None:
            self._silence_due = time.monotonic() + after

    def inject(
        self,
        kind: str,
        axis: int | None = None,
        jump_mm: float = 1.0,
        *,
        emcy_code: int | None = None,
        cycles: int | None = None,
        **options: int | None,
    ) -> None:
        """Start a fault in the emulated drives (see :meth:`DriveEmulator.inject`); ``jump_mm`` is unused.
        ``estop_input`` / ``estop_release`` open / close the e-stop circuit at ``axis``'s drive input
        (default: the first of ``estop_input_axes``).  ``options``: none other (ParameterError)."""
        if options:
            raise ParameterError(f"faults: {', '.join(options)}: this HAL's faults take no such option")
        if kind in ("estop_input", "estop_release"):
            self.set_estop_circuit(kind == "estop_input", axis)
            return
        self.emulator.inject(kind, axis, emcy_code=emcy_code, cycles=1 if cycles is None else cycles)

    def set_estop_circuit(self, pressed: bool, axis: int | None = None) -> None:
        """Press (``pressed``) or release the e-stop button wired to ``axis``'s drive: its 0x60FD bit
        goes to the e-stop level (NC: 0) or back to the healthy one; the drive reports it from the next SYNC."""
        bit = self.settings.estop_input_bit
        if bit is None:
            raise ParameterError("fault.kind: no e-stop input configured (hal.canopen.estop_input)")
        axis = self.settings.estop_input_axes[0] if axis is None else axis
        if not 0 <= axis < N_AXES:
            raise ParameterError(f"fault.axis: {axis} must be in [0, {N_AXES - 1}]")
        high = pressed != self.settings.estop_input_normally_closed
        inputs = self.emulator.digital_inputs(axis)
        self.emulator.set_digital_inputs(axis, inputs | (1 << bit) if high else inputs & ~(1 << bit))

    def read(self, tick: int) -> FloatArray:
        """As :meth:`CanopenHal.read`; the configured silence blocks here (a hung master's loop)."""
        if self._silence_due is not None and time.monotonic() >= self._silence_due:
            self._silence_due, self._silence_done = None, True
            self.silence()
            try:
                time.sleep(self.settings.silence_s)
            finally:
                self.resume()
        return super().read(tick)

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.emulator.close()
