"""The control loop in its own process, and the API process's handle on it.

Why a process: a loop thread inside the uvicorn process measured p99 periods of 18.5 ms under
HTTP load (the GIL); a separate process with SCHED_FIFO held 1.03 ms (architecture.md).

Channels between the two processes:
- commands: a duplex pipe; the loop polls it once per period *before* the cycle, so every
  command (move, gains, enable, e-stop) takes effect at a cycle boundary, and answers each;
- events: a pipe from the loop (state changes, trips, move transitions with their metrics);
- telemetry: a shared-memory ring of trace rows (one per period) that readers poll without
  ever blocking the loop; a slow reader loses old rows, never slows the writer;
- status: a small shared-memory block of loop statistics (period and compute histograms, late
  periods);
- e-stop: a shared-memory request the e-stop listener raises (server.estop.channel), checked at
  the start of every period before the command pipe, so it needs no round trip through the API.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import multiprocessing as mp
import os
import sys
import threading
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ArcsyncError
from server.estop.channel import EstopChannel
from server.loop.build import build_machine
from server.machine.refusal import CommandRefused, Reason
from server.machine.trace import N_COLUMNS

FloatArray = NDArray[np.float64]
log = logging.getLogger("arcsync.loop")

# Ring rows: the trace columns, then of that cycle [µs]: the period; the controller's compute
# (velocity estimate and controller step); the loop's whole busy time apart from the HAL
# (commands, trajectory, controller, interlocks, bookkeeping); the time inside the HAL.
RING_COLUMNS = N_COLUMNS + 4
PERIOD_COL = N_COLUMNS
COMPUTE_COL = N_COLUMNS + 1
BUSY_COL = N_COLUMNS + 2
HAL_COL = N_COLUMNS + 3
LOOP_SWITCH_INTERVAL_S = 2e-4
"""The loop process's GIL switch interval [s] (see loop_main)."""
HIST_BIN_US = 50.0
HIST_BINS = 100  # periods: 0-5 ms in 50 µs bins; the last bin collects everything longer
COMPUTE_BIN_US = 10.0
COMPUTE_BINS = 100  # compute times: 0-1 ms in 10 µs bins; the last bin collects everything longer

# Status block layout (float64 slots).
S_TICK, S_CYCLES, S_LATE, S_OVERRUNS, S_COMPUTE_MAX_US, S_PERIOD_MAX_US, S_REALTIME, S_ALIVE = range(8)
S_PEAK_FE = 8  # three slots: the peak following error per axis [mm], written every cycle
S_HIST = 11
S_CHIST = S_HIST + HIST_BINS  # controller compute
S_BHIST = S_CHIST + COMPUTE_BINS  # busy time without the HAL, same bins
S_HAL = S_BHIST + COMPUTE_BINS  # the HAL's own counters, if it keeps any (CANopen: cycles, late
HAL_SLOTS = 6  # TPDO cycles, longest run of late cycles, heartbeat age per axis [s])
STATUS_SLOTS = S_HAL + HAL_SLOTS


class LoopError(ArcsyncError):
    """The loop process is not running or did not answer in time."""


class _SharedBlock:
    """A block of shared memory: created (and unlinked on close) by the loop's parent when
    ``name`` is None, attached by name otherwise.  Subclasses map numpy views onto :attr:`_buf`
    and list them in ``_VIEWS`` so that :meth:`close` can drop them before releasing the buffer."""

    _VIEWS: tuple[str, ...] = ()

    def __init__(self, name: str | None, size: int) -> None:
        self._shm = SharedMemory(name=name, create=name is None, size=size if name is None else 0)
        self._owner = name is None
        buf = self._shm.buf
        assert buf is not None
        self._buf = buf

    @property
    def name(self) -> str:
        return self._shm.name

    def close(self) -> None:
        # Drop our numpy views first, or the buffer cannot be released.
        for view in self._VIEWS:
            delattr(self, view)
        del self._buf
        self._shm.close()
        if self._owner:
            self._shm.unlink()


class TelemetryRing(_SharedBlock):
    """A single-writer ring of trace rows in shared memory.

    The writer stores the row and then bumps the counter; a reader takes rows below the
    counter and re-checks it afterwards, discarding any row the writer may have overwritten
    meanwhile.  Readers never block the writer.
    """

    _VIEWS = ("_count", "_rows")

    def __init__(self, capacity: int, name: str | None = None) -> None:
        super().__init__(name, 8 + capacity * RING_COLUMNS * 8)
        self.capacity = capacity
        buf = self._buf
        self._count = np.ndarray((1,), dtype=np.int64, buffer=buf, offset=0)
        self._rows = np.ndarray((capacity, RING_COLUMNS), dtype=np.float64, buffer=buf, offset=8)
        if self._owner:
            self._count[0] = 0

    @property
    def count(self) -> int:
        """How many rows have ever been written."""
        return int(self._count[0])

    def write(self, row: FloatArray) -> None:
        n = int(self._count[0])
        self._rows[n % self.capacity] = row
        self._count[0] = n + 1

    def read_since(self, index: int, columns: Sequence[int] | None = None) -> tuple[FloatArray, int, int]:
        """Rows written since ``index``: (rows (k, RING_COLUMNS), the next index, rows lost).

        ``columns`` picks some columns only (rows then have ``len(columns)``): a reader that wants
        two columns of 5,000 rows need not copy all of them.
        """
        end = int(self._count[0])
        start = max(index, end - self.capacity + 1)
        lost = start - index
        width = RING_COLUMNS if columns is None else len(columns)
        if end <= start:
            return np.empty((0, width)), end, max(lost, 0)
        idx = np.arange(start, end) % self.capacity
        rows = self._rows[idx].copy() if columns is None else self._rows[np.ix_(idx, np.asarray(columns))]
        # Anything the writer lapped while we copied is unreliable: drop it.
        after = int(self._count[0])
        overwritten = max(0, after - self.capacity + 1 - start)
        if overwritten:
            rows = rows[overwritten:]
            lost += overwritten
        return rows, end, lost

    def latest(self, n: int = 1, columns: Sequence[int] | None = None) -> FloatArray:
        """The newest ``n`` rows (fewer if fewer exist), oldest first; ``columns`` as in :meth:`read_since`."""
        end = int(self._count[0])
        rows, _, _ = self.read_since(max(0, end - n), columns)
        return rows


class StatusBlock(_SharedBlock):
    """Loop statistics in shared memory: written by the loop, read by the API."""

    _VIEWS = ("values",)

    def __init__(self, name: str | None = None) -> None:
        super().__init__(name, STATUS_SLOTS * 8)
        self.values = np.ndarray((STATUS_SLOTS,), dtype=np.float64, buffer=self._buf)
        if self._owner:
            self.values[:] = 0.0


class SharedSnapshot(_SharedBlock):
    """One small JSON document in shared memory, replaced whole by the loop, read by the API.

    A sequence lock: the writer makes the sequence odd, writes, makes it even again; a reader
    copies between two reads of an equal, even sequence, and otherwise retries.  So a reader
    never blocks the loop and never sees half a document.  The loop publishes the machine's
    status here whenever a command or an event may have changed it, so that ``GET /api/state``
    needs no round trip through the loop (which answers only at cycle boundaries).
    """

    SIZE = 64 * 1024

    _VIEWS = ("_head", "_data")

    def __init__(self, name: str | None = None) -> None:
        super().__init__(name, self.SIZE)
        buf = self._buf
        self._head = np.ndarray((2,), dtype=np.int64, buffer=buf, offset=0)  # sequence, length
        self._data = np.ndarray((self.SIZE - 16,), dtype=np.uint8, buffer=buf, offset=16)
        if self._owner:
            self._head[:] = 0

    @property
    def sequence(self) -> int:
        """Even and growing: changes whenever a new document is published."""
        return int(self._head[0])

    def publish(self, document: bytes) -> None:
        if len(document) > len(self._data):
            raise LoopError(f"status: {len(document)} bytes do not fit the {len(self._data)} byte snapshot")
        seq = int(self._head[0])
        self._head[0] = seq + 1
        self._data[: len(document)] = np.frombuffer(document, dtype=np.uint8)
        self._head[1] = len(document)
        self._head[0] = seq + 2

    def read(self, attempts: int = 100) -> tuple[int, bytes] | None:
        """(sequence, document), or None if nothing is published yet or the writer kept interfering."""
        for _ in range(attempts):
            before = int(self._head[0])
            if before == 0:
                return None
            if before % 2:
                continue
            length = int(self._head[1])
            document = self._data[:length].tobytes()
            if int(self._head[0]) == before:
                return before, document
        return None


@dataclass(frozen=True)
class LoopSpec:
    """What the loop process needs to build its machine: the config file and the IPC names."""

    config_path: str
    ring_name: str
    status_name: str
    snapshot_name: str
    parent_pid: int
    estop_name: str


def _set_realtime(priority: int) -> bool:
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        log.warning("loop: real-time priority %d not granted (%s); running with normal scheduling", priority, exc)
        return False
    return True


def _raise_bus_threads(priority: int) -> None:
    """SCHED_FIFO ``priority`` (one above the loop's) for the other threads of this process.

    Those are a CANopen HAL's: python-can's notifier threads, which hand the TPDOs to the loop,
    and the emulated drives' heartbeat timers.  They block nearly always and run briefly when a
    frame arrives, so above the loop they preempt its spin before a deadline rather than wait
    for it.  Measured at 500 Hz: at normal priority 0.1-0.2 % of cycles missed the TPDO deadline;
    at the loop's own priority 1.3 % (equal FIFO threads do not share a core).
    """
    main = threading.main_thread()
    for thread in threading.enumerate():
        if thread is main or thread.native_id is None:
            continue
        try:
            os.sched_setscheduler(thread.native_id, os.SCHED_FIFO, os.sched_param(min(priority, 99)))
        except OSError as exc:
            log.warning("loop: real-time priority for thread %s not granted (%s)", thread.name, exc)


def loop_main(spec: LoopSpec, commands: Connection, events: Connection) -> None:
    """The loop process: build the machine, then run it every period until told to stop."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        machine, cfg = build_machine(spec.config_path)
    except ArcsyncError as exc:
        # A refused start (bad config, bus load, a drive that does not answer): say why at once
        # rather than let the API wait for a loop that will never be ready.
        log.error("loop: start-up refused: %s", exc)
        commands.send(("error", {"error": str(exc)}))
        return
    ring = _attach_ring(spec.ring_name)
    status = StatusBlock(spec.status_name)
    snapshot = SharedSnapshot(spec.snapshot_name)
    estop = EstopChannel(spec.estop_name)
    realtime = _set_realtime(cfg.loop.realtime_priority)
    if realtime:
        _raise_bus_threads(cfg.loop.realtime_priority + 1)
    # A thread that wants the GIL waits up to the switch interval (5 ms by default) for a busy one
    # to let go; the CANopen cycle hands frames between three threads every period.
    sys.setswitchinterval(LOOP_SWITCH_INTERVAL_S)
    st = status.values
    st[S_REALTIME] = 1.0 if realtime else 0.0
    dt = machine.dt_s
    late_s = 1.5 * dt
    stall_s = float(cfg.loop.max_period_s)
    # The loop allocates only short-lived arrays; reference counting frees them. A cyclic
    # collection pass can take milliseconds, so it is switched off here.
    gc.collect()
    gc.freeze()
    gc.disable()
    clock = time.perf_counter
    next_deadline = clock()
    last_start = next_deadline
    row = np.zeros(RING_COLUMNS)
    hal_counters = machine.hal.counters
    running = True
    snapshot.publish(_status_document(machine))
    st[S_ALIVE] = time.time()
    commands.send(("ready", {"realtime": realtime, "pid": os.getpid()}))
    try:
        while running:
            start = clock()
            period = start - last_start
            last_start = start
            changed = False
            if period > stall_s and machine.armed:
                # The loop itself was stopped or starved (the API reported loop_stalled meanwhile):
                # the axes ran on the last command all that time.  A trip, like any other.
                machine.fail_safe(
                    "loop_stalled",
                    f"the loop's period was {period * 1e3:.0f} ms (limit "
                    f"{stall_s * 1e3:.0f} ms): the axes ran on the last command meanwhile",
                )
                changed = True
            if estop.pending():
                # Before the command pipe: whatever queues there, the e-stop is first in this period.
                _estop_from_port(machine, estop)
                changed = True
            while commands.poll():
                changed = True
                message = commands.recv()
                if message is None:
                    running = False
                    break
                req_id, op, args = message
                try:
                    commands.send((req_id, {"ok": True, "result": machine.handle(op, args)}))
                except CommandRefused as exc:
                    commands.send((req_id, {"ok": False, "reason": exc.reason.value, "error": str(exc)}))
                except ArcsyncError as exc:
                    commands.send((req_id, {"ok": False, "reason": Reason.INVALID.value, "error": str(exc)}))
                except Exception as exc:
                    # A command that breaks the machine is a fault of the loop, not of the request.
                    _loop_error(machine, f"command {op}", exc)
                    commands.send(
                        (req_id, {"ok": False, "reason": Reason.FAILED.value, "error": f"{op}: loop_error: {exc!r}"})
                    )
            if not running:
                break
            try:
                trace = machine.cycle()
            except Exception as exc:
                # Whatever raised, the axes get a zero command and a disabled HAL, and the loop keeps
                # running (publishing state, answering reset) rather than dying with the drives on.
                _loop_error(machine, "period", exc)
                trace = _fault_row(machine)
                machine.tick += 1
            # The HAL's share is kept apart: with the sim HAL it is the simulated plant, work that a
            # real drive does on its own processor and no part of the controller's budget.
            hal_s = machine.hal_time_s
            busy = clock() - start - hal_s
            compute = machine.step_time_s
            row[:N_COLUMNS] = trace
            row[PERIOD_COL] = period * 1e6
            row[COMPUTE_COL] = compute * 1e6
            row[BUSY_COL] = busy * 1e6
            row[HAL_COL] = hal_s * 1e6
            ring.write(row)
            estop.publish_tick(machine.tick)
            if machine.events:
                events.send(machine.events)
                machine.events = []
                changed = True
            if changed:
                snapshot.publish(_status_document(machine))
            st[S_PEAK_FE : S_PEAK_FE + 3] = machine.peak_following_error_mm
            if hal_counters is not None:
                st[S_HAL : S_HAL + HAL_SLOTS] = hal_counters
            n = st[S_CYCLES] = st[S_CYCLES] + 1
            st[S_TICK] = machine.tick
            if n > 1:
                if period > late_s:
                    st[S_LATE] += 1
                st[S_HIST + min(int(period * 1e6 / HIST_BIN_US), HIST_BINS - 1)] += 1
                st[S_PERIOD_MAX_US] = max(st[S_PERIOD_MAX_US], period * 1e6)
            st[S_COMPUTE_MAX_US] = max(st[S_COMPUTE_MAX_US], compute * 1e6)
            st[S_CHIST + min(int(compute * 1e6 / COMPUTE_BIN_US), COMPUTE_BINS - 1)] += 1
            st[S_BHIST + min(int(busy * 1e6 / COMPUTE_BIN_US), COMPUTE_BINS - 1)] += 1
            st[S_ALIVE] = time.time()
            if machine.tick % 100 == 0 and os.getppid() != spec.parent_pid:
                log.error("loop: the API process (pid %d) is gone; disabling the HAL and exiting", spec.parent_pid)
                break  # the API process died: stop driving (the HAL is disabled below)
            next_deadline += dt
            now = clock()
            if now > next_deadline + dt:
                # More than a period behind: do not burst to catch up, restart the schedule.
                st[S_OVERRUNS] += 1
                next_deadline = now
                continue
            remaining = next_deadline - now
            if remaining > 3e-4:
                time.sleep(remaining - 3e-4)
            while clock() < next_deadline:
                pass
    except (EOFError, BrokenPipeError, ConnectionResetError):
        # The API's end of a pipe closed: the API process is gone (killed, crashed).
        log.error("loop: the API process's pipe closed; it is gone; disabling the HAL and exiting")
    finally:
        # Whatever ended the loop, the drives are left disabled.
        with contextlib.suppress(Exception):
            machine.hal.disable()
        log.info("loop: HAL disabled")
    machine.hal.close()
    ring.close()
    status.close()
    snapshot.close()
    estop.close()


def _estop_from_port(machine: Any, estop: EstopChannel) -> None:
    """Latch the e-stop the listener raised, audited with its source, and acknowledge it."""
    try:
        machine.handle("estop", {})
        machine.events.append({"type": "estop", "source": "estop_port", "tick": machine.tick})
    except Exception as exc:
        _loop_error(machine, "e-stop from the e-stop port", exc)  # torque goes either way
    estop.acknowledge(machine.tick)


def _loop_error(machine: Any, where: str, exc: BaseException) -> None:
    """Trip ``loop_error`` with the traceback in the event log (see :meth:`Machine.fail_safe`)."""
    detail = "".join(traceback.format_exception(exc))
    log.error("loop: %s raised; tripping loop_error\n%s", where, detail)
    machine.fail_safe("loop_error", f"the loop's {where} raised {type(exc).__name__}: {exc}", detail)


def _fault_row(machine: Any) -> FloatArray:
    """A trace row for a period that raised: the state (fault), the last measurement, zero command."""
    from server.machine.trace import COL, STATE_CODES, row_vector

    row = np.full(N_COLUMNS, np.nan)
    row[COL["tick"]] = machine.tick
    row[COL["t_s"]] = machine.t_s
    row[COL["state"]] = STATE_CODES[machine.state]
    row[COL["move_id"]] = -1
    measured = machine.measured_mm
    row_vector(row, "measured_mm")[:] = measured
    row_vector(row, "desired_mm")[:] = measured
    row_vector(row, "command_v")[:] = 0.0
    for name in ("velocity_mm_s", "tracking_error_mm", "sync_error_mm"):
        row_vector(row, name)[:] = 0.0
    return row


def _status_document(machine: Any) -> bytes:
    """The machine's status as JSON, without the fields that change every cycle (tick, peak
    following error: those are in the status block)."""
    status = machine.status()
    for key in ("tick", "peak_following_error_mm"):
        status.pop(key, None)
    if machine.hal.reports_emcy:
        status["last_emcy"] = machine.hal.last_emcy
    return json.dumps(status).encode("utf-8")


def _attach_ring(name: str) -> TelemetryRing:
    shm = SharedMemory(name=name)
    capacity = (shm.size - 8) // (RING_COLUMNS * 8)
    shm.close()
    return TelemetryRing(capacity, name)


class LoopClient:
    """The API process's handle on the loop process: start, call, events, telemetry, stop."""

    def __init__(self, config_path: Path, ring_seconds: float = 10.0, sample_period_s: float = 1e-3) -> None:
        self.config_path = config_path
        capacity = int(ring_seconds / sample_period_s)
        self.ring = TelemetryRing(capacity)
        self.status = StatusBlock()
        self.snapshot = SharedSnapshot()
        self.estop = EstopChannel()
        self._cached: tuple[int, dict[str, Any]] = (-1, {})
        ctx = mp.get_context("spawn")
        self._commands, child_commands = ctx.Pipe(duplex=True)
        self._events, child_events = ctx.Pipe(duplex=False)
        spec = LoopSpec(
            str(config_path), self.ring.name, self.status.name, self.snapshot.name, os.getpid(), self.estop.name
        )
        self.process = ctx.Process(
            target=loop_main, args=(spec, child_commands, child_events), name="arcsync-loop", daemon=True
        )
        self._lock = threading.Lock()
        self._next_id = 0
        self.realtime = False
        self.process.start()
        child_commands.close()
        child_events.close()
        if not self._commands.poll(30.0):
            self.stop()
            raise LoopError("loop: the loop process did not start within 30 s")
        tag, info = self._commands.recv()
        if tag == "error":
            self.stop()
            raise LoopError(f"loop: start-up refused: {info['error']}")
        self.realtime = bool(info.get("realtime"))

    @property
    def events(self) -> Connection:
        return self._events

    def call(self, op: str, timeout_s: float = 2.0, **args: Any) -> dict[str, Any]:
        """Send one command; returns the loop's answer ``{"ok": ..., ...}`` (applied at a cycle boundary)."""
        with self._lock:
            if not self.process.is_alive():
                raise LoopError("loop: the loop process is not running")
            self._next_id += 1
            req_id = self._next_id
            self._commands.send((req_id, op, args))
            deadline = time.monotonic() + timeout_s
            while True:
                left = deadline - time.monotonic()
                if left <= 0 or not self._commands.poll(left):
                    raise LoopError(f"loop: no answer to {op} within {timeout_s} s")
                got_id, answer = self._commands.recv()
                if got_id == req_id:
                    return dict(answer)

    def machine_status(self) -> dict[str, Any]:
        """The machine's status (as the ``status`` command answers it) without a round trip: the
        loop's latest published snapshot plus the tick and peak following error of the status block."""
        got = self.snapshot.read()
        if got is None:
            raise LoopError("loop: no status published yet")
        seq, document = got
        if seq != self._cached[0]:
            self._cached = (seq, json.loads(document))
        status = dict(self._cached[1])
        values = self.status.values
        status["tick"] = int(values[S_TICK])
        status["peak_following_error_mm"] = [float(x) for x in values[S_PEAK_FE : S_PEAK_FE + 3]]
        return status

    def stop(self) -> None:
        with self._lock, contextlib.suppress(BrokenPipeError, OSError):
            self._commands.send(None)
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(2.0)
        self.ring.close()
        self.status.close()
        self.snapshot.close()
        self.estop.close()
