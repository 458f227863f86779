"""The control loop in its own process (the API process's handle on it is ``server.loop.client``).

Why a process: a loop thread inside the uvicorn process measured p99 periods of 18.5 ms under
HTTP load (the GIL); a separate process with SCHED_FIFO held 1.03 ms (architecture.md).

Channels between the two processes:
- commands: a duplex pipe; the loop polls it *before* the cycle in every period whose count
  of messages sent (the status block's one slot the API writes) changed, so every command
  (move, gains, enable, e-stop) takes effect at a cycle boundary, and answers each;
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
import os
import select
import sys
import threading
import time
import traceback
from multiprocessing.connection import Connection

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ArcsyncError
from arcsync_core.warmup import freeze, warm_up
from server.estop.channel import EstopChannel
from server.loop.build import build_machine
from server.loop.messages import LoopSpec, Ready, StartRefused
from server.loop.shared import (
    BUSY_COL,
    COMPUTE_BIN_US,
    COMPUTE_BINS,
    COMPUTE_COL,
    HAL_COL,
    HIST_BIN_US,
    HIST_BINS,
    PERIOD_COL,
    RING_COLUMNS,
    SharedSnapshot,
    StatusBlock,
    attach_ring,
)
from server.loop.timing import LATE_FACTOR, phased, quiet_gc, set_realtime, wait_period
from server.machine.commands import Answer, Refusal, Request, Result
from server.machine.commands import Estop as EstopCommand
from server.machine.machine import Machine
from server.machine.refusal import CommandRefused, Reason
from server.machine.rehearsal import Rehearsal
from server.machine.trace import N_COLUMNS

FloatArray = NDArray[np.float64]
log = logging.getLogger("arcsync.loop")

LOOP_SWITCH_INTERVAL_S = 2e-4
"""The loop process's GIL switch interval [s] (see loop_main)."""
REHEARSAL_MIN_S = 1e-4
"""The next period is rehearsed in the spin (:mod:`server.machine.rehearsal`), again and again,
while at least this long remains to the deadline [s] (a cold rehearsal took 20-40 µs here and a
warm one 15-20 before the period became one compiled call; warm, back to back, it now takes ~4),
so that the last one ends shortly before the period it prepares: the longer the spin
after it, the more of the period's code and data another core's work evicts meanwhile (rehearsed
once at the spin's start, the period's busy time p50 was 35 µs; rehearsed to the end, 29 µs, in
interleaved runs).  A rehearsal must never delay the period, so it also gives up
:data:`REHEARSAL_MARGIN_S` before the deadline."""
PIPE_BACKSTOP_PERIODS = 100
"""The command pipe is polled at a period's start only when the API's count of messages sent
(:attr:`StatusBlock.commands_sent`, raised after each send) changed since the last poll; after
every this-many-th period's work it is polled whatever the count says, and what that finds is read
at the next start: a hang-up (the API gone) and a message sent without counting are found within
this many periods.  A ``poll(0)`` on the pipe cost the loop
process's period p50 1.6 µs and p99 5.1 µs (a system call on a VM); the count is one read of
shared memory."""
REHEARSAL_MARGIN_S = 5e-5
"""A rehearsal stops at its next stage boundary once the deadline is this near [s]."""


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


def loop_main(commands: Connection, events: Connection) -> None:
    """The loop process: load the kernel, take its :class:`LoopSpec` from ``commands`` (the API
    process sends it once this process runs), build the machine, then run it every period until
    told to stop."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    # The kernel is compiled (first run of a version on a machine) or loaded before the first
    # period, and frozen before the loop starts: a period never waits on the compiler.
    log.info("loop: %s", warm_up(batch=False).describe())
    # A first full collection now, before the bring-up: with the compiler and the web of imports
    # loaded it takes 100+ ms, and after the bring-up the drives would count it as a master that
    # fell silent (their consumer time is ~100 ms).  What survives is frozen, so the collection
    # after the build (quiet_gc) only looks at what the build made.
    gc.collect()
    gc.freeze()
    # The spec was sent while this process imported and loaded the kernel; None (or a closed
    # pipe) means the API process gave this start up before it was told anything.
    try:
        spec: LoopSpec | None = commands.recv()
    except (EOFError, OSError):
        return
    if spec is None:
        return
    try:
        machine, cfg = build_machine(spec.config_path)
    except ArcsyncError as exc:
        # A refused start (bad config, bus load, a drive that does not answer): say why at once
        # rather than let the API wait for a loop that will never be ready.
        log.error("loop: start-up refused: %s", exc)
        commands.send(StartRefused(str(exc)))
        return
    freeze()
    ring = attach_ring(spec.ring_name)
    ring.pretouch()
    status = StatusBlock(spec.status_name)
    snapshot = SharedSnapshot(spec.snapshot_name)
    estop = EstopChannel(spec.estop_name)
    realtime = set_realtime(cfg.loop.realtime_priority)
    if realtime:
        _raise_bus_threads(cfg.loop.realtime_priority + 1)
    # A thread that wants the GIL waits up to the switch interval (5 ms by default) for a busy one
    # to let go; the CANopen cycle hands frames between three threads every period.
    sys.setswitchinterval(LOOP_SWITCH_INTERVAL_S)
    status.realtime = 1.0 if realtime else 0.0
    dt = machine.dt_s
    late_s = LATE_FACTOR * dt
    stall_s = float(cfg.loop.max_period_s)
    quiet_gc()
    clock = time.perf_counter
    next_deadline = phased(clock(), dt)
    last_start = clock()
    row = np.zeros(RING_COLUMNS)
    trace = row[:N_COLUMNS]  # the machine writes each period's trace row here, in place
    hal_counters = machine.hal.counters
    running = True
    snapshot.publish(status_document(machine))
    status.alive = time.time()
    commands.send(Ready(realtime, os.getpid()))
    # The status block's counters and histograms, kept here too: the loop is their only writer,
    # so it never needs to read them back (each named slot costs a float conversion).
    cycles = late_periods = 0
    period_max_us = compute_max_us = 0.0
    period_histogram = status.period_histogram
    compute_histogram = status.compute_histogram
    busy_histogram = status.busy_histogram
    peak_following_error_mm = status.peak_following_error_mm
    hal_slots = status.hal_counters
    # One poll object for the command pipe, made once: ``Connection.poll`` builds a selector on
    # every call, which cost the period 7 µs (hot) to 30 µs (after a sleep) for the usual "nothing".
    # Any event counts as readable, as for ``Connection.poll``: a hang-up (the API gone) too, and
    # the ``recv`` then raises EOFError.
    pipe = select.poll()
    pipe.register(commands.fileno(), select.POLLIN)
    rehearsal = Rehearsal()
    # The API's count of messages sent, and its value at the last poll (NaN: poll at once).
    commands_sent = status.commands_sent_slot
    polled_at_sent = float("nan")

    def rehearse(deadline_s: float) -> None:
        # Whatever ran on this core during the sleep evicted the period's code and data: bring
        # them back in the spin, which would idle anyway (the results are thrown away), until
        # the deadline is near.
        while deadline_s - clock() > REHEARSAL_MIN_S:
            estop.pending()
            _ = commands_sent[0]
            rehearsal.run(machine, deadline_s - REHEARSAL_MARGIN_S)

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
            sent = commands_sent[0]
            # Read before the poll: a message counted after this read is found in the next period.
            if sent != polled_at_sent:
                polled_at_sent = sent
                while pipe.poll(0):
                    changed = True
                    message = commands.recv()
                    if message is None:
                        running = False
                        break
                    commands.send(_answer(machine, message))
            if not running:
                break
            try:
                machine.cycle_into(trace)
            except Exception as exc:
                # Whatever raised, the axes get a zero command and a disabled HAL, and the loop keeps
                # running (publishing state, answering reset) rather than dying with the drives on.
                _loop_error(machine, "period", exc)
                trace[:] = machine.fault_row()
                machine.tick += 1
            # The HAL's share is kept apart: with the sim HAL it is the simulated plant, work that a
            # real drive does on its own processor and no part of the controller's budget.
            hal_s = machine.hal_time_s
            busy_us = (clock() - start - hal_s) * 1e6
            compute_us = machine.step_time_s * 1e6
            period_us = period * 1e6
            row[PERIOD_COL] = period_us
            row[COMPUTE_COL] = compute_us
            row[BUSY_COL] = busy_us
            row[HAL_COL] = hal_s * 1e6
            ring.write(row)
            estop.publish_tick(machine.tick)
            if machine.events:
                events.send(machine.events)
                machine.events = []
                changed = True
            if changed:
                snapshot.publish(status_document(machine))
            peak_following_error_mm[:] = machine.peak_following_error_mm
            if hal_counters is not None:
                hal_slots[:] = hal_counters
            cycles += 1
            status.cycles = cycles
            status.tick = machine.tick
            if cycles > 1:
                if period > late_s:
                    late_periods += 1
                    status.late_periods = late_periods
                period_histogram[min(int(period_us / HIST_BIN_US), HIST_BINS - 1)] += 1
                if period_us > period_max_us:
                    period_max_us = status.period_max_us = period_us
            if compute_us > compute_max_us:
                compute_max_us = status.compute_max_us = compute_us
            compute_histogram[min(int(compute_us / COMPUTE_BIN_US), COMPUTE_BINS - 1)] += 1
            busy_histogram[min(int(busy_us / COMPUTE_BIN_US), COMPUTE_BINS - 1)] += 1
            status.alive = time.time()
            if machine.tick % 100 == 0 and os.getppid() != spec.parent_pid:
                log.error("loop: the API process (pid %d) is gone; disabling the HAL and exiting", spec.parent_pid)
                break  # the API process died: stop driving (the HAL is disabled below)
            if cycles % PIPE_BACKSTOP_PERIODS == 0 and pipe.poll(0):
                # The backstop, after the period's work rather than in it (after the sleep, the
                # system call cost the period 10+ µs, in 1 % of periods: the busy time's p99):
                # what it finds is read at the next period's start, as a counted message would be.
                polled_at_sent = float("nan")
            # The same wait as the bare-loop probe's (server.loop.timing): sleep, then spin, the
            # spin's start spent rehearsing the next period.
            next_deadline, overran = wait_period(next_deadline, dt, rehearse)
            if overran:
                status.overruns += 1  # more than a period behind: the schedule restarted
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


def _answer(machine: Machine, request: Request) -> Answer:
    """Apply one command to the machine and answer it: the result, or the refusal (its reason).

    Any other error is a fault of the loop, not of the request: the machine trips ``loop_error``."""
    command = request.command
    try:
        outcome: Result | Refusal = machine.handle(command)
    except CommandRefused as exc:
        outcome = Refusal(exc.reason, str(exc))
    except ArcsyncError as exc:
        outcome = Refusal(Reason.INVALID, str(exc))
    except Exception as exc:
        _loop_error(machine, f"command {command.op}", exc)
        outcome = Refusal(Reason.FAILED, f"{command.op}: loop_error: {exc!r}")
    return Answer(request.id, outcome)


def _estop_from_port(machine: Machine, estop: EstopChannel) -> None:
    """Latch the e-stop the listener raised, audited with its source, and acknowledge it."""
    try:
        machine.handle(EstopCommand())
        machine.events.append({"type": "estop", "source": "estop_port", "tick": machine.tick})
    except Exception as exc:
        _loop_error(machine, "e-stop from the e-stop port", exc)  # torque goes either way
    estop.acknowledge(machine.tick)


def _loop_error(machine: Machine, where: str, exc: BaseException) -> None:
    """Trip ``loop_error`` with the traceback in the event log (see :meth:`Machine.fail_safe`)."""
    detail = "".join(traceback.format_exception(exc))
    log.error("loop: %s raised; tripping loop_error\n%s", where, detail)
    machine.fail_safe("loop_error", f"the loop's {where} raised {type(exc).__name__}: {exc}", detail)


def status_document(machine: Machine) -> bytes:
    """The machine's status as JSON, without the fields that change every cycle (tick, peak
    following error: those are in the status block)."""
    status = machine.status()
    for key in ("tick", "peak_following_error_mm"):
        status.pop(key, None)
    if machine.hal.reports_emcy:
        status["last_emcy"] = machine.hal.last_emcy
    return json.dumps(status).encode("utf-8")
