"""Identification on the live machine: run the excitation, fit the trace, apply the result.

A session (:class:`IdentifySession`) is one identification: the service designs an excitation
that fits the soft limits and the command budget of the controller's parameter box, queues a
move to its start and the excitation itself (one loop command, so both or neither), waits for
the excitation's run to be recorded, fits θ1, θ2 and Coulomb friction per axis, and stores the
fitted samples with the result as a run of kind ``identify``.  The session's id is that run's.

Nothing here bypasses the machine: the excitation is a move like any other, so every interlock
(soft limits, following error, synchronisation, e-stop) is live, and a stop or an e-stop aborts
it.  An aborted or failed session applies nothing.  Applying (:meth:`IdentifyRunner.apply`)
sets θ0 and the boxes of every adaptive controller in one loop command, validated as a whole,
and writes a new config file beside the one in use; it never overwrites a file.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import yaml

from arcsync_core.errors import ArcsyncError, ConfigError
from arcsync_core.identification import Excitation, design_excitation, fit_trace
from server.config import ArcsyncConfig, parse_config
from server.machine.commands import ApplyIdentification, Command, Identify, Result
from server.machine.moves import ExcitationRequest, MoveRequest
from server.machine.refusal import Reason
from server.machine.trace import COL, axis_columns
from server.service.errors import ServiceError
from server.service.move_book import MoveBook
from server.service.requests import IdentifyRequest
from server.service.storage import Storage

log = logging.getLogger("arcsync.identify")

FIT_COLUMNS: tuple[str, ...] = (
    "t_s",
    "measured_mm_0",
    "measured_mm_1",
    "measured_mm_2",
    "command_v_0",
    "command_v_1",
    "command_v_2",
)
"""Columns of an ``identify`` run's trace: exactly the samples the fit used, named as in a move's
trace so that its CSV goes straight into ``arcsync identify --trace``."""

MIN_SPEED_MM_S = 8.0
"""Samples slower than this are left out of the fit (stiction and Stribeck friction) [mm/s]."""
POSITION_SPEED_MM_S = 30.0
"""Peak speed of the move to the excitation's start [mm/s] (halved limits if those are lower)."""
POSITION_ACCEL_MM_S2 = 300.0
"""Peak acceleration of that move [mm/s²]."""
GRACE_S = 30.0
"""How long past its planned end a session waits for its runs before it fails [s]."""

SessionState = Literal["positioning", "exciting", "fitting", "done", "failed", "aborted"]
FINAL: frozenset[str] = frozenset({"done", "failed", "aborted"})


@dataclass
class IdentifySession:
    """One identification, as ``GET /api/identify/{id}`` shows it."""

    id: int
    request: IdentifyRequest
    excitation: Excitation
    position_move: int | None
    excitation_move: int
    planned_s: float
    started_at: float = field(default_factory=time.time)
    state: SessionState = "positioning"
    progress: float = 0.0
    message: str | None = None
    result: dict[str, Any] | None = None
    applied: dict[str, Any] | None = None
    done: threading.Event = field(default_factory=threading.Event)

    def public(self) -> dict[str, Any]:
        exc = self.excitation
        return {
            "id": self.id,
            "run_id": self.id,
            "state": self.state,
            "progress": round(self.progress, 4),
            "message": self.message,
            "position_move": self.position_move,
            "excitation_move": self.excitation_move,
            "excitation": {
                "start_mm": exc.start_mm.tolist(),
                "speed_mm_s": exc.speed_mm_s,
                "cruise_s": exc.cruise_s,
                "n_strokes": exc.n_strokes,
                "duration_s": exc.duration_s,
                "extent_mm": [e.tolist() for e in exc.extent_mm()],
            },
            "planned_s": self.planned_s,
            "started_at": self.started_at,
            "result": self.result,
            "applied": self.applied,
        }


def _positioning_duration_s(distance_mm: float, max_velocity_mm_s: float, max_acceleration_mm_s2: float) -> float:
    """A cycloidal move's duration for ``distance_mm``: peak v = 2d/T, peak a = 2πd/T² [s]."""
    v = min(POSITION_SPEED_MM_S, 0.5 * max_velocity_mm_s)
    a = min(POSITION_ACCEL_MM_S2, 0.5 * max_acceleration_mm_s2)
    return max(0.5, 2.0 * distance_mm / v, math.sqrt(2.0 * math.pi * distance_mm / a))


class MachineAccess(Protocol):
    """What identification needs of the service: the config, the machine (through the loop),
    the move book, storage and the audit.  :class:`server.service.service.Service` is one; the
    service passes itself, so this module never imports it."""

    cfg: ArcsyncConfig
    config_path: Path
    dt_s: float
    storage: Storage
    moves: MoveBook

    def call(self, command: Command) -> Result: ...
    def gains(self, controller: str | None = None) -> dict[str, Any]: ...
    def machine_status(self) -> dict[str, Any]: ...
    def latest(self) -> np.ndarray: ...
    def refuse_on_low_disk(self) -> None: ...
    def audit(self, what: str, before: Any = None, after: Any = None, actor: str = "api") -> None: ...
    def audited(self, what: str, actor: str, body: Any = None) -> contextlib.AbstractContextManager[None]: ...


class IdentifyRunner:
    """Starts sessions, follows them on a thread each, and applies their results."""

    def __init__(self, service: MachineAccess) -> None:
        self.svc = service
        self.lock = threading.Lock()
        self.sessions: dict[int, IdentifySession] = {}
        self.current: IdentifySession | None = None

    # ---- start --------------------------------------------------------------------------
    def design(self, request: IdentifyRequest) -> Excitation:
        """The excitation for the machine's soft limits and the ARC box now in force."""
        cfg = self.svc.cfg
        s = cfg.safety
        theta_max = np.asarray(self.svc.gains("arc")["gains"]["theta_max"], dtype=np.float64)
        try:
            return design_excitation(
                s.soft_min_mm,
                s.soft_max_mm,
                command_limit_v=cfg.plant.command_limit_v,
                theta1_max_v_s2_mm=theta_max[:, 0],
                theta2_max_v_s_mm=theta_max[:, 1],
                friction_max_v=np.abs(theta_max[:, 2]),
                command_fraction=request.command_fraction,
                max_velocity_mm_s=s.max_velocity_mm_s,
                max_acceleration_mm_s2=s.max_acceleration_mm_s2,
                n_strokes=request.n_strokes,
                min_speed_mm_s=MIN_SPEED_MM_S,
            )
        except ArcsyncError as exc:
            raise ServiceError(Reason.INVALID, f"identify: {exc}") from None

    def start(self, request: IdentifyRequest, actor: str = "api") -> IdentifySession:
        """Queue the excitation and follow it; refused (409) unless enabled, at standstill, idle,
        and (507) while the disk is nearly full.  A refusal is audited."""
        with self.svc.audited("identify", actor, request.model_dump()):
            return self._start(request, actor)

    def _start(self, request: IdentifyRequest, actor: str) -> IdentifySession:
        svc = self.svc
        # One at a time: the check of the current session and the start are under one lock.
        with self.lock:
            if self.current is not None and self.current.state not in FINAL:
                raise ServiceError(
                    Reason.CONFLICT, f"identify: session {self.current.id} is still {self.current.state}"
                )
            status = svc.machine_status()
            if status.get("state") != "enabled" or status.get("queue") or status.get("running") is not None:
                doing = "with moves queued" if status.get("queue") else status.get("state", "unknown")
                raise ServiceError(
                    Reason.CONFLICT, f"identify: the machine is {doing}; identification needs enabled and at standstill"
                )
            svc.refuse_on_low_disk()
            excitation = self.design(request)
            peak_v, peak_a = excitation.peaks()
            here = np.asarray(svc.latest()[axis_columns("desired_mm")], dtype=np.float64)
            distance = float(np.max(np.abs(excitation.start_mm - here)))
            # Ids are taken in the move book and kept only if the loop accepts (or gives no answer).
            kinds = (["identify_position"] if distance > 1e-6 else []) + ["identify_excitation"]
            with svc.moves.opening([{"kind": kind} for kind in kinds]) as ids:
                position_id = ids[0] if len(ids) == 2 else None
                excitation_id = ids[-1]
                position_s = self._queue(excitation, distance, position_id, excitation_id, peak_v, peak_a)
            params = {
                "request": request.model_dump(),
                "position_move": position_id,
                "excitation_move": excitation_id,
                "speed_mm_s": excitation.speed_mm_s,
                "cruise_s": excitation.cruise_s,
                "duration_s": excitation.duration_s,
                "start_mm": excitation.start_mm.tolist(),
                "sample_period_s": svc.dt_s,
            }
            run_id = svc.storage.create_run("identify", params, FIT_COLUMNS)
            planned = position_s + excitation.duration_s + svc.cfg.loop.settle_s
            session = IdentifySession(run_id, request, excitation, position_id, excitation_id, planned)
            self.sessions[run_id] = session
            self.current = session
        svc.audit(
            f"identify {run_id}",
            None,
            {"request": request.model_dump(), "excitation_move": excitation_id, "position_move": position_id},
            actor,
        )
        threading.Thread(
            target=self._follow, args=(session, actor), name=f"arcsync-identify-{run_id}", daemon=True
        ).start()
        return session

    def _queue(
        self,
        excitation: Excitation,
        distance: float,
        position_id: int | None,
        excitation_id: int,
        peak_v: float,
        peak_a: float,
    ) -> float:
        """Send the positioning move (if any) and the excitation to the loop as one command, and
        return the positioning move's duration [s].  Both are in the move book already (see
        :meth:`MoveBook.opening`: a refusal takes them out again)."""
        svc = self.svc
        limits = svc.cfg.safety
        position = None
        position_s = 0.0
        if position_id is not None:
            position_s = _positioning_duration_s(
                distance, min(limits.max_velocity_mm_s), min(limits.max_acceleration_mm_s2)
            )
            start = excitation.start_mm
            position = MoveRequest(
                position_id, (float(start[0]), float(start[1]), float(start[2])), "cycloidal", position_s
            )
        exc_request = ExcitationRequest(excitation_id, excitation, peak_v, peak_a)
        svc.call(Identify(position, exc_request))
        return position_s

    def get(self, session_id: int) -> IdentifySession:
        session = self.sessions.get(session_id)
        if session is None:
            raise ServiceError(Reason.NOT_FOUND, f"identify/{session_id}: no such identification in this server's life")
        return session

    # ---- follow -------------------------------------------------------------------------
    def _move_state(self, move_id: int) -> dict[str, Any]:
        return self.svc.moves.get(move_id) or {}

    def _follow(self, session: IdentifySession, actor: str) -> None:
        try:
            self._run(session, actor)
        except Exception as exc:  # a session must always end, whatever went wrong
            log.exception("identify: session %s failed", session.id)
            self._end(session, "failed", f"identify: internal error: {exc}")

    def _end(self, session: IdentifySession, state: SessionState, message: str | None) -> None:
        session.state = state
        session.message = message
        if state != "done":
            try:
                run_state: Literal["aborted", "failed"] = "aborted" if state == "aborted" else "failed"
                self.svc.storage.finish_run(session.id, run_state, None, message or state)
                self.svc.storage.add_event(
                    "identify", f"identification {session.id} {state}: {message}", run_id=session.id
                )
            except ArcsyncError:
                log.warning("identify: could not record the end of session %s", session.id)
        session.done.set()

    def _run(self, session: IdentifySession, actor: str) -> None:
        svc = self.svc
        deadline = time.monotonic() + session.planned_s + GRACE_S
        ids = [i for i in (session.position_move, session.excitation_move) if i is not None]
        while True:
            moves = [self._move_state(i) for i in ids]
            for move in moves:
                if move.get("state") in ("aborted", "failed"):
                    reason = move.get("reason") or move["state"]
                    self._end(
                        session,
                        "aborted",
                        f"identify: move {move['id']} {move['state']} ({reason}); nothing was applied",
                    )
                    return
            exc_move = moves[-1]
            if exc_move.get("state") == "running":
                session.state = "exciting"
                started = exc_move.get("started_tick")
                if started is not None:
                    elapsed = float(svc.latest()[COL["t_s"]]) - int(started) * svc.dt_s
                    session.progress = min(1.0, max(0.0, elapsed / session.excitation.duration_s))
            if exc_move.get("state") == "done" and exc_move.get("run_id") is not None:
                run = svc.storage.get_run(int(exc_move["run_id"]))
                if run["state"] != "running":
                    break
            if time.monotonic() > deadline:
                self._end(
                    session,
                    "failed",
                    f"identify: the excitation did not finish within {session.planned_s + GRACE_S:.0f} s",
                )
                return
            time.sleep(0.1)
        session.state = "fitting"
        session.progress = 1.0
        columns, rows = svc.storage.trace(int(exc_move["run_id"]))
        index = {name: i for i, name in enumerate(columns)}
        t_s = rows[:, index["t_s"]]
        position = rows[:, [index[f"measured_mm_{a}"] for a in range(3)]]
        command = rows[:, [index[f"command_v_{a}"] for a in range(3)]]
        try:
            result = fit_trace(
                t_s,
                position,
                command,
                command_limit_v=svc.cfg.plant.command_limit_v,
                min_speed_mm_s=MIN_SPEED_MM_S,
                command_delay_s=float(svc.machine_status().get("command_lag_s", 0.0)),
            )
        except ArcsyncError as exc:
            self._end(session, "failed", f"identify: the fit refused the trace: {exc}")
            return
        summary = result.summary()
        svc.storage.append_trace(session.id, np.column_stack([t_s, position, command]))
        svc.storage.finish_run(session.id, "done", summary, f"from move {session.excitation_move}")
        svc.storage.add_event(
            "identify", f"identification {session.id} done", detail=_brief(summary), run_id=session.id
        )
        session.result = summary
        if session.request.apply:
            try:
                session.applied = self.apply(session.id, actor)
            except ArcsyncError as exc:
                session.message = f"identify: fitted, but apply was refused: {exc}"
        session.state = "done"
        session.done.set()

    # ---- apply --------------------------------------------------------------------------
    def apply(self, run_id: int, actor: str = "api") -> dict[str, Any]:
        """Set θ0 and the boxes of the adaptive controllers from identify run ``run_id``, and write
        the config beside the one in use.  Refused (and nothing changed, and the refusal audited)
        if either fails."""
        with self.svc.audited(f"apply identification {run_id}", actor):
            return self._apply(run_id, actor)

    def _apply(self, run_id: int, actor: str) -> dict[str, Any]:
        svc = self.svc
        run = svc.storage.get_run(run_id)
        if run["kind"] != "identify" or run["state"] != "done" or not run.get("metrics"):
            raise ServiceError(
                Reason.CONFLICT,
                f"apply: run {run_id} is a {run['state']} {run['kind']} run; only a done "
                "identify run has a result to apply",
            )
        axes = run["metrics"]["axes"]
        theta0 = [[a["theta1_v_s2_mm"], a["theta2_v_s_mm"], 0.0] for a in axes]
        values = {
            "theta0": theta0,
            "theta_min": [a["box_min"] for a in axes],
            "theta_max": [a["box_max"] for a in axes],
        }
        # Clamp θ0 into its box: the box always holds its estimate, but JSON round trips are exact
        # only to the last bit, and the controllers compare strictly.
        for axis in range(3):
            for j in range(3):
                lo, hi = values["theta_min"][axis][j], values["theta_max"][axis][j]
                theta0[axis][j] = min(max(theta0[axis][j], lo), hi)
        text, path = self._new_config(run_id, values)
        before = svc.gains("arc")["gains"]
        result = svc.call(ApplyIdentification.of(values))
        try:
            with path.open("x", encoding="utf-8") as f:
                f.write(text)
        except OSError as exc:
            previous = {k: before[k] for k in ("theta0", "theta_min", "theta_max")}
            svc.call(ApplyIdentification.of(previous))
            raise ServiceError(
                Reason.FAILED, f"apply: cannot write {path}: {exc.strerror}; the gains were restored"
            ) from None
        svc.audit(f"apply identification {run_id}", {k: before[k] for k in values}, values, actor)
        applied = {
            "run_id": run_id,
            "config_path": str(path),
            "controllers": result["controllers"],
            "applied_tick": result["applied_tick"],
            **values,
        }
        if run_id in self.sessions:
            self.sessions[run_id].applied = applied
        return applied

    def _new_config(self, run_id: int, values: dict[str, list[list[float]]]) -> tuple[str, Path]:
        """The config in use with the identified estimates, validated, and a free path beside it."""
        source = self.svc.config_path
        data = yaml.safe_load(source.read_text(encoding="utf-8"))
        estimates = data.setdefault("controllers", {}).setdefault("estimates", {})
        for j, name in enumerate(("theta1_v_s2_mm", "theta2_v_s_mm", "d_v")):
            estimates[name] = {
                key: [float(values[field][axis][j]) for axis in range(3)]
                for key, field in (("initial", "theta0"), ("min", "theta_min"), ("max", "theta_max"))
            }
        try:
            parse_config(data, f"identified config of run {run_id}")
        except ConfigError as exc:
            raise ServiceError(Reason.INVALID, f"apply: {exc}") from None
        stamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
        header = (
            f"# {source.name} with the estimates identified by arcsync (identify run {run_id}, {stamp}).\n"
            "# controllers.estimates: initial = the fitted θ1, θ2 (d: 0); min/max = the estimate widened by\n"
            "# 3 standard errors and 20 %. Everything else is as in the source file (comments dropped).\n"
        )
        text = header + yaml.safe_dump(data, sort_keys=False)
        path = source.with_name(f"{source.stem}.identified-{run_id}.yaml")
        n = 2
        while path.exists():
            path = source.with_name(f"{source.stem}.identified-{run_id}-{n}.yaml")
            n += 1
        return text, path


def _brief(summary: dict[str, Any]) -> dict[str, Any]:
    """The estimates of each axis, for the event log."""
    keys = ("theta1_v_s2_mm", "theta2_v_s_mm", "coulomb_positive_v", "coulomb_negative_v", "nrmse")
    return {"axes": [{k: a[k] for k in keys} for a in summary["axes"]]}
