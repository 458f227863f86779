"""Motion programs: a list of moves and dwells repeated ``cycles`` times, run through the move queue.

A program is checked whole before anything moves (:mod:`server.service.program_check`), is
refused unless the machine is enabled, at standstill, with nothing queued, and then one thread
feeds its segments to the queue a few ahead of the one running (``LOOKAHEAD``), so that the moves
run back to back while a stop or a trip never leaves a long queue behind.  Each segment is an
ordinary move (the same path as ``POST /api/moves``: audited, checked again by the machine, its
run recorded); its record carries ``program: {id, cycle, segment}``.

Per cycle, the maximum tracking and synchronisation errors over its moves are stored as one row
of the program's run (kind ``program``), so ``/api/runs/{id}/trace.csv`` is the per-cycle table.
A program ends ``done`` after its last cycle; ``stopped`` at the end of the cycle under way after
``POST /api/programs/{id}/stop``; ``aborted`` when a move of it is aborted or fails (a stop, a
trip, an e-stop: the reason is the move's, with the fault), when the machine leaves enabled, or
after ``POST /api/programs/{id}/abort`` (a controlled stop at once).  A restart never resumes a
program: its run is marked interrupted and nothing is queued.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from arcsync_core.feasibility import WorstPlant, worst_plant
from arcsync_core.registry import REGISTRY
from server.config import ArcsyncConfig
from server.machine.commands import Command, GetGains, Result
from server.machine.refusal import Reason
from server.machine.safety import safety_limits
from server.machine.trace import COL
from server.service.errors import ServiceError
from server.service.move_book import FINISHED, MoveBook
from server.service.program_check import PlannedSegment, check_program
from server.service.recorder import Recorder
from server.service.requests import MoveCreate, ProgramCreate
from server.service.storage import Storage

log = logging.getLogger("arcsync.programs")

ProgramState = Literal["running", "stopping", "done", "stopped", "aborted", "failed"]
PROGRAM_FINAL: frozenset[str] = frozenset({"done", "stopped", "aborted", "failed"})
CYCLE_COLUMNS = ("cycle", "max_tracking_error_mm", "max_sync_error_mm", "first_move_id", "started_tick", "ended_tick")
"""The program run's trace: one row per finished cycle (cycle counted from 1)."""
LOOKAHEAD = 4
"""Segments queued beyond the one running: enough that the queue never runs dry between two of
the runner's looks (``POLL_S``) for segments of ≥ 5 periods, few enough that a stop clears little."""
POLL_S = 0.02
"""How often the runner looks at its moves [s]."""
CAUSE_WAIT_S = 0.5
"""How long a program ended by a fault waits for the recorder to book the fault's cause [s]."""
RUN_STATE = {"done": "done", "stopped": "done", "aborted": "aborted", "failed": "failed"}
"""The program run's stored state by the program's final state."""


@dataclass
class Cycle:
    """One finished cycle: the maxima over its moves [mm] and its ticks."""

    cycle: int
    max_tracking_error_mm: float
    max_sync_error_mm: float
    first_move_id: int
    started_tick: int
    ended_tick: int

    def row(self) -> list[float]:
        return [float(getattr(self, name)) for name in CYCLE_COLUMNS]

    def public(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in CYCLE_COLUMNS}


@dataclass
class Program:
    """A program of this server's life (its id is its run's)."""

    id: int
    request: ProgramCreate
    segments: list[PlannedSegment]
    actor: str
    state: ProgramState = "running"
    message: str | None = None
    cycle: int = 1
    segment: int = 0
    cycles: list[Cycle] = field(default_factory=list)
    created_at: float = field(default_factory=time.time)
    ended_at: float | None = None
    stop_requested: bool = False
    done: threading.Event = field(default_factory=threading.Event)

    @property
    def segments_done(self) -> int:
        return len(self.cycles) * len(self.segments)

    def public(self, with_cycles: bool = True) -> dict[str, Any]:
        total = self.request.cycles * len(self.segments)
        out: dict[str, Any] = {
            "id": self.id,
            "run_id": self.id,
            "name": self.request.name,
            "state": self.state,
            "message": self.message,
            "cycles": self.request.cycles,
            "cycles_done": len(self.cycles),
            "cycle": self.cycle,
            "segment": self.segment,
            "progress": round(min(1.0, (len(self.cycles) * len(self.segments) + self.segment) / total), 4),
            "segments": [s.model_dump() for s in self.request.segments],
            "created_at": self.created_at,
            "ended_at": self.ended_at,
            "summary": summary(self.cycles),
        }
        if with_cycles:
            out["per_cycle"] = [c.public() for c in self.cycles]
        return out


def summary(cycles: list[Cycle]) -> dict[str, Any] | None:
    """The maxima over all cycles, and the first and last cycle's (warm-up drift shows between them)."""
    if not cycles:
        return None
    return {
        "max_tracking_error_mm": max(c.max_tracking_error_mm for c in cycles),
        "max_sync_error_mm": max(c.max_sync_error_mm for c in cycles),
        "first_cycle": cycles[0].public(),
        "last_cycle": cycles[-1].public(),
    }


class ProgramHost(Protocol):
    """What programs need of the service (:class:`server.service.service.Service` is one; it passes
    itself, so this module never imports it): the config, the loop, the move book, storage, audit."""

    cfg: ArcsyncConfig
    dt_s: float
    storage: Storage
    moves: MoveBook
    recorder: Recorder

    def call(self, command: Command) -> Result: ...
    def command(self, op: str, actor: str = "api") -> dict[str, Any]: ...
    def cancel_move(self, move_id: int, actor: str = "api") -> dict[str, Any]: ...
    def queue_move(
        self, body: MoveCreate, actor: str = "api", program: Mapping[str, Any] | None = None
    ) -> dict[str, Any]: ...
    def machine_status(self) -> dict[str, Any]: ...
    def latest(self) -> np.ndarray: ...
    def refuse_on_low_disk(self) -> None: ...
    def audit(self, what: str, before: Any = None, after: Any = None, actor: str = "api") -> None: ...
    def audited(self, what: str, actor: str, body: Any = None) -> contextlib.AbstractContextManager[None]: ...


class ProgramRunner:
    """One program at a time; the programs of this server's life by id."""

    def __init__(self, svc: ProgramHost) -> None:
        self.svc = svc
        self.programs: dict[int, Program] = {}
        self._lock = threading.Lock()
        self._current: Program | None = None
        self._limits = safety_limits(svc.cfg)

    # ---- start ---------------------------------------------------------------------------
    def start(self, request: ProgramCreate, actor: str = "api") -> Program:
        """Check the program whole and start it; refused (422) naming the segment that fails,
        (409) unless the machine is enabled at standstill with nothing queued and no program
        running, (507) on low disk.  Audited either way."""
        with self.svc.audited("start program", actor, request.model_dump()):
            with self._lock:
                if self._current is not None and self._current.state not in PROGRAM_FINAL:
                    raise ServiceError(
                        Reason.CONFLICT, f"programs: program {self._current.id} is running; stop it or wait for it"
                    )
                self.svc.refuse_on_low_disk()
                start_mm = self._standstill_position()
                planned = check_program(
                    request.segments,
                    request.cycles,
                    start_mm,
                    self._limits,
                    self._worst_plant(),
                    self.svc.cfg.plant.command_limit_v,
                    self.svc.dt_s,
                )
                run_id = self.svc.storage.create_run("program", request.model_dump(), CYCLE_COLUMNS)
                program = Program(run_id, request, planned, actor)
                self.programs[run_id] = program
                self._current = program
            thread = threading.Thread(
                target=self._follow, args=(program, start_mm), name=f"arcsync-program-{run_id}", daemon=True
            )
            thread.start()
        self.svc.audit(f"start program {run_id}", None, request.model_dump(), actor)
        return program

    def _standstill_position(self) -> np.ndarray:
        """Where the axes are held [mm] (3,); refused (409) unless enabled, at standstill, idle."""
        status = self.svc.machine_status()
        busy = (
            "moving"
            if status.get("running") is not None
            else "with moves queued"
            if status.get("queue_length")
            else "jogging"
            if status.get("jogging")
            else "braking"
            if status.get("braking")
            else "identifying"
            if status.get("identifying") is not None
            else None
        )
        state = str(status.get("state"))
        if state != "enabled" or busy is not None:
            raise ServiceError(
                Reason.CONFLICT,
                f"programs: the machine is {busy or state}; a program needs enabled, at standstill, nothing queued",
            )
        row = self.svc.latest()
        return np.asarray([row[COL[f"desired_mm_{axis}"]] for axis in range(3)], dtype=np.float64)

    def _worst_plant(self) -> WorstPlant:
        """The worst plant of the box in force, as the machine takes it (``MachineCore.worst_plant``):
        the active adaptive controller's box, or under PID the last configured adaptive one's."""
        active = self.svc.call(GetGains(None))
        gains = active["gains"]
        if not (isinstance(gains, dict) and "theta0" in gains):
            gains = None
            for spec in reversed(REGISTRY):
                with contextlib.suppress(ServiceError):
                    other = self.svc.call(GetGains(spec.name))["gains"]
                    if isinstance(other, dict) and "theta0" in other:
                        gains = other
                        break
            if gains is None:
                raise ServiceError(Reason.CONFLICT, "programs: no adaptive controller is configured to give the box")
        return worst_plant(gains["theta_max"], gains["theta_min"], gains["theta0"], self._limits.nominal_margin)

    # ---- stop, abort, read ---------------------------------------------------------------
    def stop(self, program_id: int, actor: str = "api") -> dict[str, Any]:
        """End the program at the end of the cycle under way (nothing more is queued after it)."""
        with self.svc.audited(f"stop program {program_id}", actor):
            program = self._live(program_id, "stop")
            program.stop_requested = True
            if program.state == "running":
                program.state = "stopping"
        self.svc.audit(f"stop program {program_id}", None, {"at": "end of cycle", "cycle": program.cycle}, actor)
        return program.public(with_cycles=False)

    def abort(self, program_id: int, actor: str = "api") -> dict[str, Any]:
        """End the program now: a controlled stop of the machine (the queue is cleared)."""
        with self.svc.audited(f"abort program {program_id}", actor):
            program = self._live(program_id, "abort")
            program.stop_requested = True
            self._end(program, "aborted", f"aborted by {actor} in cycle {program.cycle}")
            self.svc.command("stop", actor=actor)
        self.svc.audit(f"abort program {program_id}", None, {"cycle": program.cycle}, actor)
        return program.public(with_cycles=False)

    def _live(self, program_id: int, what: str) -> Program:
        program = self.programs.get(program_id)
        if program is None:
            raise ServiceError(Reason.NOT_FOUND, f"programs/{program_id}: no such program in this server's life")
        if program.state in PROGRAM_FINAL:
            raise ServiceError(Reason.CONFLICT, f"programs/{program_id}: {what}: the program is {program.state}")
        return program

    def get(self, program_id: int) -> dict[str, Any]:
        """A program of this server's life, or one stored by an earlier one (from its run)."""
        program = self.programs.get(program_id)
        if program is not None:
            return program.public()
        run = self.svc.storage.get_run(program_id)
        if run["kind"] != "program":
            raise ServiceError(Reason.NOT_FOUND, f"programs/{program_id}: run {program_id} is a {run['kind']} run")
        return stored_public(run, self.svc.storage.trace(program_id)[1])

    def recent(self, limit: int) -> list[dict[str, Any]]:
        """The newest programs (stored runs, with the live state of this server's), newest first."""
        out = []
        for run in self.svc.storage.list_runs(limit=limit, kind="program"):
            live = self.programs.get(int(run["id"]))
            out.append(live.public(with_cycles=False) if live is not None else stored_public(run, None))
        return out

    # ---- the runner thread ---------------------------------------------------------------
    def _follow(self, program: Program, start_mm: np.ndarray) -> None:
        try:
            self._run(program, start_mm)
        except Exception as exc:  # a program must always end, whatever went wrong
            log.exception("programs: program %s failed", program.id)
            self._end(program, "failed", f"internal error: {type(exc).__name__}: {exc}")
            with contextlib.suppress(Exception):
                self.svc.command("stop", actor=f"program {program.id}")

    def _run(self, program: Program, start_mm: np.ndarray) -> None:
        svc = self.svc
        n_seg = len(program.segments)
        total = program.request.cycles * n_seg
        queued: list[tuple[int, int]] = []  # (step index, move id) of moves queued and not yet counted
        results: dict[int, dict[str, Any]] = {}  # move id -> its finished record
        next_step = 0
        last_target = (float(start_mm[0]), float(start_mm[1]), float(start_mm[2]))
        cycle_moves: list[int] = []
        actor = f"{program.actor} (program {program.id})"
        stop_after: int | None = None  # after a stop: the last cycle that runs
        while program.state not in PROGRAM_FINAL:
            if program.stop_requested and stop_after is None:
                stop_after = self._cut(program, queued, n_seg, actor)
                queued = [(step, i) for step, i in queued if step // n_seg < stop_after]
                if len(program.cycles) >= stop_after:
                    self._end(program, "stopped", f"stopped after cycle {len(program.cycles)}")
                    return
            # Queue up to LOOKAHEAD beyond the running one, never past the cycle a stop ends.
            last_step = total if stop_after is None else stop_after * n_seg
            while len(queued) <= LOOKAHEAD and next_step < min(total, last_step):
                seg = program.segments[next_step % n_seg]
                targets = seg.targets_mm if seg.targets_mm is not None else last_target
                body = MoveCreate.model_validate(
                    {"targets_mm": list(targets), "profile": seg.profile, "duration_s": seg.duration_s}
                )
                tag = {"id": program.id, "cycle": next_step // n_seg + 1, "segment": seg.index}
                try:
                    answer = svc.queue_move(body, actor=actor, program=tag)
                except ServiceError as exc:
                    where = f"cycle {tag['cycle']} segment {seg.index}"
                    self._end(program, "aborted", f"{where}: {exc.detail}{self._cause('; ')}")
                    return
                queued.append((next_step, int(answer["id"])))
                last_target = targets
                next_step += 1
            # Count the moves that have ended, in order.
            while queued:
                step, move_id = queued[0]
                move = svc.moves.get(move_id) or {}
                if move.get("state") not in FINISHED:
                    break
                if move["state"] != "done":
                    why = move.get("reason") or move["state"]
                    where = f"move {move_id} (cycle {step // n_seg + 1}, segment {step % n_seg}) {move['state']}"
                    self._end(program, "aborted", f"{where}: {why}{self._cause('; ')}")
                    return
                results[move_id] = move
                cycle_moves.append(move_id)
                queued.pop(0)
                program.segment = (step % n_seg) + 1
                if program.segment == n_seg:
                    self._finish_cycle(program, [results.pop(i) for i in cycle_moves])
                    cycle_moves = []
                    program.segment = 0
                    if len(program.cycles) == program.request.cycles:
                        self._end(program, "done", None)
                        return
                    if stop_after is not None and len(program.cycles) >= stop_after:
                        self._end(program, "stopped", f"stopped after cycle {len(program.cycles)}")
                        return
                    program.cycle = len(program.cycles) + 1
            state = svc.machine_status().get("state")
            if state not in ("enabled", "moving") and program.state not in PROGRAM_FINAL:
                # A trip, an e-stop or a disable (its moves are aborted too): the machine's cause.
                self._end(program, "aborted", f"in cycle {program.cycle}: the machine is {state}{self._cause('; ')}")
                return
            time.sleep(POLL_S)

    def _cut(self, program: Program, queued: list[tuple[int, int]], n_seg: int, actor: str) -> int:
        """After a stop: the cycle under way (that of the newest move of the program that has
        started; moves run back to back, so the next cycle's first move starts while the last one
        of this cycle settles), whose end ends the program.  The later cycles' queued moves are
        cancelled, newest first; one that starts meanwhile makes its cycle the one under way."""
        started = [step for step, i in queued if (self.svc.moves.get(i) or {}).get("state") != "queued"]
        if started:
            cycle = max(started) // n_seg + 1
        elif queued:
            cycle = queued[0][0] // n_seg + 1
        else:
            return len(program.cycles)
        for step, move_id in reversed(queued):
            if step // n_seg + 1 <= cycle:
                break
            try:
                self.svc.cancel_move(move_id, actor=actor)
            except ServiceError:  # it started before the cancel reached the loop
                return step // n_seg + 1
        return cycle

    def _cause(self, prefix: str) -> str:
        """The machine's fault, if it is in one: ``<prefix>fault <code>: <message>``, else ''.  The
        recorder books a trip from the same drain as the moves it aborted, maybe just after them:
        a faulted or e-stopped machine is given a few drains to name its cause."""
        deadline = time.monotonic() + CAUSE_WAIT_S
        while True:
            fault = self.svc.recorder.fault
            if fault is not None:
                return f"{prefix}fault {fault['code']}: {fault['message']}"
            state = self.svc.machine_status().get("state")
            if state == "estop":
                return f"{prefix}e-stop"
            if state != "fault" or time.monotonic() > deadline:
                return f"{prefix}the machine is {state}" if state not in ("enabled", "moving") else ""
            time.sleep(POLL_S)

    def _finish_cycle(self, program: Program, moves: list[dict[str, Any]]) -> None:
        metrics = [m.get("metrics") or {} for m in moves]
        cycle = Cycle(
            len(program.cycles) + 1,
            max(float(m.get("max_tracking_error_mm", float("nan"))) for m in metrics),
            max(float(m.get("max_sync_error_mm", float("nan"))) for m in metrics),
            int(moves[0]["id"]),
            int(moves[0].get("started_tick", -1)),
            # The cycle's own last move's end, not the machine's tick when the runner looked: by
            # then the next cycle's first move (queued ahead) had started.
            int(moves[-1].get("ended_tick", -1)),
        )
        program.cycles.append(cycle)
        self.svc.storage.append_trace(program.id, np.asarray([cycle.row()], dtype=np.float64))

    def _end(self, program: Program, state: ProgramState, message: str | None) -> None:
        with self._lock:
            if program.state in PROGRAM_FINAL:
                return
            program.state = state
            program.message = message
            program.ended_at = time.time()
        try:
            self.svc.storage.finish_run(program.id, RUN_STATE[state], summary(program.cycles), message)  # type: ignore[arg-type]
            self.svc.storage.add_event(
                "program", f"program {program.id} {state}" + (f": {message}" if message else ""), run_id=program.id
            )
        except Exception:
            log.warning("programs: could not record the end of program %s", program.id)
        program.done.set()


def stored_public(run: dict[str, Any], rows: Any) -> dict[str, Any]:
    """A program of an earlier server's life, from its run (``rows``: its per-cycle trace, or None)."""
    params = run["params"]
    cycles = (
        []
        if rows is None
        else [Cycle(int(r[0]), float(r[1]), float(r[2]), int(r[3]), int(r[4]), int(r[5])) for r in rows]
    )
    state = {"interrupted": "aborted"}.get(run["state"], run["state"])
    out: dict[str, Any] = {
        "id": run["id"],
        "run_id": run["id"],
        "name": params.get("name"),
        "state": state,
        "message": run.get("message"),
        "cycles": params.get("cycles"),
        "cycles_done": run.get("n_samples"),
        "segments": params.get("segments"),
        "created_at": run.get("created_at"),
        "ended_at": run.get("ended_at"),
        "summary": run.get("metrics"),
    }
    if rows is not None:
        out["per_cycle"] = [c.public() for c in cycles]
    return out
