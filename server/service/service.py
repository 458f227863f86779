"""The service layer: every action on the machine, shared by REST and the operator console.

Each write validates, goes through the loop (which applies it at a cycle boundary), and is
written to the audit log with who asked (``api`` or ``console``), before and after.  Refusals
raise :class:`ServiceError` carrying the HTTP status and a message naming field, value and bound.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from arcsync_core.errors import ArcsyncError, ConfigError
from arcsync_core.registry import REGISTRY, gain_ranges
from server.auth import load_or_create_token
from server.config import ArcsyncConfig, load_config
from server.config.building import build
from server.estop.port import EstopPort, EstopPortSettings
from server.loop.client import LoopClient, LoopError
from server.machine.commands import (
    CancelMove,
    Command,
    Disable,
    Enable,
    Estop,
    GetGains,
    InjectFault,
    JogAxes,
    JsonValue,
    QueueMove,
    Reset,
    ResetPeakFollowingError,
    Result,
    SetController,
    SetGains,
    Stop,
)
from server.machine.moves import MoveRequest
from server.machine.refusal import CommandRefused, Reason
from server.service.audit import RefusalAudit
from server.service.config_save import save_config
from server.service.errors import LoopUnanswered, ServiceError
from server.service.experiments import ExperimentRunner
from server.service.identify import IdentifyRunner
from server.service.loop_view import LoopView
from server.service.move_book import FINISHED, RESTART_REASON, MoveBook
from server.service.programs import ProgramRunner
from server.service.recorder import Recorder, state_of
from server.service.requests import (
    ConfigSave,
    ExperimentCreate,
    FaultInject,
    GainsPatch,
    JogCommand,
    MoveCreate,
    ScopeArm,
    TuningCreate,
)
from server.service.retention import RetentionPolicy, disk_check, enforce
from server.service.scope import Scope
from server.service.storage import NotFound, Storage
from server.service.tuning import TuningRunner

STATE_COMMANDS: dict[str, type[Enable | Disable | Estop | Reset | Stop]] = {
    "enable": Enable,
    "disable": Disable,
    "estop": Estop,
    "reset": Reset,
    "stop": Stop,
}
"""The commands :meth:`Service.command` takes by name (the REST paths and the console's buttons)."""
HOUSEKEEPING_TICK_S = 1.0
"""The housekeeping thread wakes this often [s]: it flushes the refusal audit's counts each time and
enforces retention every ``storage.enforce_interval_s``."""


class Service:
    """Everything the routes share, created by the lifespan."""

    def __init__(self, config_path: Path, http_status: Callable[[Reason], int], estop_port: int | None = None) -> None:
        """``http_status``: how the API answers a refusal of each reason (recorded by the refusal audit).
        ``estop_port``: where the e-stop listener binds (0: any free port), None: ``server.estop.port``
        (which is None for "the API's port + 1", resolved by the caller that knows the API's port)."""
        self.config_path = config_path
        self.http_status = http_status
        self.cfg: ArcsyncConfig = load_config(config_path)
        _, scenario, controllers = build(config_path)
        self.controllers_at_start = controllers
        self.dt_s = scenario.sample_period_s
        data_dir = Path(self.cfg.server.data_dir)
        if not data_dir.is_absolute():
            data_dir = config_path.parent / data_dir
        self.data_dir = data_dir
        self.token = load_or_create_token(data_dir)
        self.storage = Storage(data_dir / "arcsync.sqlite3")
        interrupted = self.storage.mark_interrupted()
        self.refusals = RefusalAudit(self.storage)
        st = self.cfg.storage
        self.retention = RetentionPolicy(st.retention_days, st.max_trace_mb, st.min_free_disk_mb)
        # At start, before anything records: a restart after a long run frees its space first.
        enforce(self.storage, self.retention)
        self.storage.end_unfinished_moves(sorted(FINISHED), RESTART_REASON)
        self.moves = MoveBook(self.storage)
        self.loop = LoopClient(config_path, sample_period_s=self.dt_s)
        loop = self.loop
        self.view = LoopView(
            self.cfg.hal.kind,
            self.cfg.loop.stall_timeout_s,
            self.dt_s,
            data_dir,
            self.retention,
            loop.ring,
            loop.status,
            loop.snapshot,
            loop.process.is_alive,
        )
        self.estop_port: EstopPort | None = None
        try:
            self.estop_port = self._start_estop_port(estop_port)
        except BaseException:
            self.loop.stop()
            self.storage.close()
            raise
        self.recorder = Recorder(self.loop, self.storage, self.moves, self.dt_s)
        self.experiments = ExperimentRunner(config_path, self.storage)
        self.tuning = TuningRunner(config_path, data_dir, self.storage)
        self.identify = IdentifyRunner(self)
        self.programs = ProgramRunner(self)
        self.scope = Scope(self.storage, self.dt_s)
        self.recorder.add_row_listener(self.scope.on_rows)
        self.recorder.add_listener(self.scope.on_event)
        self.storage.add_event(
            "state",
            "server started; machine disabled",
            detail={"interrupted_runs": interrupted, "realtime": self.loop.realtime},
        )
        self.recorder.start()
        self.started_at = time.time()
        self._housekeeping_stop = threading.Event()
        self._housekeeping = threading.Thread(target=self._housekeep, name="arcsync-housekeeping", daemon=True)
        self._housekeeping.start()

    def _housekeep(self) -> None:
        """Flush the refusal audit's counts every tick and enforce retention every
        ``storage.enforce_interval_s`` (a failure is logged by the event, never fatal)."""
        due = time.monotonic() + self.cfg.storage.enforce_interval_s
        while not self._housekeeping_stop.wait(HOUSEKEEPING_TICK_S):
            try:
                self.refusals.flush()
                if time.monotonic() >= due:
                    due = time.monotonic() + self.cfg.storage.enforce_interval_s
                    enforce(self.storage, self.retention)
            except Exception as exc:  # keep housekeeping alive; say what failed where it is read
                with contextlib.suppress(Exception):
                    self.storage.add_event("error", f"housekeeping failed: {type(exc).__name__}: {exc}")

    def storage_status(self) -> dict[str, Any]:
        """Free disk on the data directory's filesystem against its floor (for /api/state and /healthz)."""
        return self.view.storage_status()

    def _start_estop_port(self, port: int | None) -> EstopPort | None:
        e = self.cfg.server.estop
        if not e.enabled:
            return None
        bind = e.port if port is None else port
        settings = EstopPortSettings(
            self.loop.estop.name,
            self.token,
            e.host,
            0 if bind is None else bind,
            e.max_connections,
            e.max_header_bytes,
            e.header_timeout_s,
            e.ack_timeout_s,
            os.getpid(),
            e.realtime_priority,
        )
        return EstopPort(settings)

    def close(self) -> None:
        for runner in (self.tuning, self.experiments):
            with contextlib.suppress(Exception):
                runner.close()
        with contextlib.suppress(Exception):
            self.loop.call(Disable())
        self._housekeeping_stop.set()
        self._housekeeping.join(5.0)
        with contextlib.suppress(Exception):
            self.refusals.flush()
        self.recorder.stop()
        if self.estop_port is not None:
            self.estop_port.stop()
        self.loop.stop()
        self.storage.close()

    def loop_stalled(self) -> dict[str, Any] | None:
        """A ``loop_stalled`` fault while the loop's heartbeat is late or the loop is gone, else None
        (see :meth:`server.service.loop_view.LoopView.loop_stalled`)."""
        return self.view.loop_stalled()

    def call(self, command: Command) -> Result:
        """Run a command in the loop; a refusal becomes a ServiceError of its reason with the loop's message."""
        stalled = self.loop_stalled()
        if stalled is not None:
            raise ServiceError(Reason.UNAVAILABLE, f"{command.op}: {stalled['message']}")
        try:
            return self.loop.call(command)
        except LoopError as exc:
            raise LoopUnanswered(Reason.UNAVAILABLE, str(exc)) from None
        except CommandRefused as exc:
            raise ServiceError(exc.reason, str(exc)) from None

    def audit(self, what: str, before: Any = None, after: Any = None, actor: str = "api") -> None:
        self.storage.add_event("write", what, actor=actor, before=before, after=after)

    @contextlib.contextmanager
    def audited(self, what: str, actor: str, body: Any = None) -> Iterator[None]:
        """Write a refusal raised inside the block to the audit log (what, who, why, the body),
        then let it go on to the caller.  REST and the console both come through here."""
        try:
            yield
        except ArcsyncError as exc:
            reason = getattr(exc, "reason", Reason.NOT_FOUND if isinstance(exc, NotFound) else Reason.INVALID)
            self.refusals.refused(what, actor, str(exc), self.http_status(reason), body)
            raise

    def refuse_on_low_disk(self) -> None:
        """Refuse (507 Insufficient Storage) while the data directory's filesystem is nearly full."""
        why = disk_check(self.data_dir, self.retention)
        if why is not None:
            raise ServiceError(Reason.INSUFFICIENT_STORAGE, why)

    # ---- the writes, shared by REST and the console ------------------------------------
    def command(self, op: str, actor: str = "api") -> dict[str, Any]:
        """enable, disable, estop, reset or stop."""
        with self.audited(op, actor):
            before = state_of(self.latest())
            result = self.call(STATE_COMMANDS[op]())
        self.audit(op, {"state": before}, result, actor)
        if op == "reset":
            self.recorder.clear_fault()
        return result

    def queue_move(
        self, body: MoveCreate, actor: str = "api", program: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """Queue a move; its id is taken only if the loop accepts it (the next accepted move's id
        follows the last accepted one, whatever was refused in between).  ``program``: the program
        segment it is (``{id, cycle, segment}``), kept in its record."""
        with self.audited("queue move", actor, body.model_dump()):
            if body.duration_s is None and (body.max_velocity_mm_s is None or body.max_acceleration_mm_s2 is None):
                raise ServiceError(
                    Reason.INVALID, "duration_s: give duration_s, or max_velocity_mm_s and max_acceleration_mm_s2"
                )
            self.refuse_on_low_disk()
            # Entered in the book before the loop can start it: the recorder may see it run first.
            ask = {**body.model_dump(), **({"program": dict(program)} if program else {})}
            with self.moves.opening([ask]) as (move_id,):
                request = MoveRequest(
                    move_id,
                    (body.targets_mm[0], body.targets_mm[1], body.targets_mm[2]),
                    body.profile,
                    body.duration_s,
                    _tuple(body.max_velocity_mm_s),
                    _tuple(body.max_acceleration_mm_s2),
                    _tuple(body.max_jerk_mm_s3),
                )
                result = self.call(QueueMove(request))
        self.audit(f"queue move {move_id}", None, body.model_dump(), actor)
        return {"id": move_id, "state": "queued", "position_in_queue": result["position_in_queue"]}

    def cancel_move(self, move_id: int, actor: str = "api") -> dict[str, Any]:
        with self.audited(f"cancel move {move_id}", actor):
            result = self.call(CancelMove(move_id))
        self.moves.advance(
            move_id, "aborted", reason="cancelled"
        )  # the loop has answered: no need to wait for its event
        self.audit(f"cancel move {move_id}", None, result, actor)
        return result

    def jog(self, body: JogCommand, actor: str = "api") -> dict[str, Any]:
        """Start, renew or release a jog.  Only a start and a release are audited: the renewals
        of a held button arrive ten times a second and would bury the log."""
        with self.audited("jog", actor, body.model_dump()):
            jogging_before = bool(self.machine_status().get("jogging"))
            result = self.call(JogAxes(body.direction, body.speed_mm_s, body.hold_s))
        if body.direction == 0 or not jogging_before:
            self.audit("jog release" if body.direction == 0 else "jog start", None, body.model_dump(), actor)
        return result

    def reset_peak_following_error(self, actor: str = "api") -> dict[str, Any]:
        with self.audited("reset peak following error", actor):
            result = self.call(ResetPeakFollowingError())
        self.audit("reset peak following error", None, result, actor)
        return result

    def inject_fault(self, body: FaultInject, actor: str = "api") -> dict[str, Any]:
        """The sim HAL's (or emulated drives') fault injection, for tests."""
        with self.audited(f"inject fault {body.kind}", actor, body.model_dump()):
            result = self.call(InjectFault(body.kind, body.axis, body.jump_mm, body.emcy_code, body.cycles))
        self.audit(f"inject fault {body.kind}", None, body.model_dump(), actor)
        return result

    def start_experiment(self, body: ExperimentCreate, actor: str = "api") -> dict[str, Any]:
        """Start a batch experiment; one at a time (409), checked and started atomically."""
        with self.audited("start experiment", actor, body.model_dump()):
            if len(set(body.controllers)) != len(body.controllers):
                raise ServiceError(Reason.INVALID, f"controllers: {body.controllers} lists a controller twice")
            exp = self.experiments.start_experiment(list(body.controllers), body.trials, body.seed)
        self.audit(f"start experiment {exp.id}", None, body.model_dump(), actor)
        return exp.public()

    def start_tuning(self, body: TuningCreate, actor: str = "api") -> dict[str, Any]:
        """Start a tuning campaign offline; one at a time (409).  The space file is validated
        against the config here, before anything starts: a bad one is refused (422) naming its key."""
        with self.audited("start tuning", actor, body.model_dump()):
            space_path = self.config_path.parent / body.space
            if not space_path.is_file():
                raise ServiceError(
                    Reason.INVALID, f"space: {body.space!r}: no such space file beside the config ({space_path.parent})"
                )
            cores = os.cpu_count() or 1
            if body.workers > cores:
                raise ServiceError(Reason.INVALID, f"workers: {body.workers} is above the {cores} cores of this host")
            from server.tuning.space import load_space

            try:
                load_space(space_path, self.config_path)
            except ConfigError as exc:
                raise ServiceError(Reason.INVALID, f"space: {exc}") from None
            tuning = self.tuning.start_campaign(space_path, body.budget, body.trials, body.seed, body.workers)
        self.audit(f"start tuning {tuning.id}", None, body.model_dump(), actor)
        return tuning.public()

    def apply_tuning(self, tuning_id: int, actor: str = "api") -> dict[str, Any]:
        """Apply a finished campaign's best point to ARC through the gains API (validated whole,
        applied at one cycle boundary, audited), at standstill only, and save it as a new config
        beside the one in use (never over it).  The observer bandwidth is not a live gain: it is
        in the saved config and takes effect when the service starts on it."""
        with self.audited(f"apply tuning {tuning_id}", actor, {"tuning": tuning_id}):
            found = self.tuning.require(tuning_id)
            if found.state != "done" or not found.results:
                raise ServiceError(
                    Reason.CONFLICT, f"tuning/{tuning_id}: is {found.state}; only a finished one applies"
                )
            status = self.machine_status()
            if status.get("state") == "moving" or status.get("braking"):
                raise ServiceError(
                    Reason.CONFLICT, "apply tuned gains: the axes are moving; apply at standstill (after the move)"
                )
            from server.tuning.gains import live_gains
            from server.tuning.write_config import write_beside

            point = {str(k): float(v) for k, v in found.results["best"]["point"].items()}
            current = self.gains("arc")["gains"]
            changes, not_live = live_gains(point, current)
            header = (
                f"{self.config_path.name} with the best point of tuning campaign {tuning_id} "
                f"(arcsync tune: space {found.space}, seed {found.seed}, budget {found.budget}), applied by {actor}."
            )
            # The config first (written and loaded back), then the gains: a refusal of either
            # leaves nothing half-applied.
            try:
                path = write_beside(self.config_path, point, tuning_id, header)
            except ConfigError as exc:
                raise ServiceError(Reason.INVALID, f"apply tuned gains: {exc}") from None
            try:
                result = self.patch_gains(GainsPatch(controller="arc", gains=changes), actor) if changes else {}
            except BaseException:
                path.unlink(missing_ok=True)
                raise
        out = {
            "tuning": tuning_id,
            "controller": "arc",
            "applied": sorted(changes),
            "applied_tick": result.get("applied_tick"),
            "not_live": not_live,
            "config_path": str(path),
        }
        self.audit(f"apply tuning {tuning_id}", None, out, actor)
        return out

    def gains(self, controller: str | None = None) -> dict[str, Any]:
        """The gains in force and their declared ranges (unit, min, max), which every write must meet."""
        result = self.call(GetGains(controller))
        return {**result, "ranges": gain_ranges(str(result["controller"]))}

    def patch_gains(self, body: GainsPatch, actor: str = "api") -> dict[str, Any]:
        with self.audited("gains", actor, body.model_dump()):
            before = self.call(GetGains(body.controller))
            kind = body.controller or str(before["controller"])
            result = self.call(SetGains(kind, dict(body.gains)))
        before_gains, after_gains = _gains(before), _gains(result)
        self.audit(
            f"gains of {kind}",
            {k: before_gains.get(k) for k in body.gains},
            {k: after_gains.get(k) for k in body.gains},
            actor,
        )
        return result

    def set_controller(self, kind: str, actor: str = "api") -> dict[str, Any]:
        with self.audited("controller", actor, {"controller": kind}):
            result = self.call(SetController(kind))
        self.audit("controller", {"controller": result["before"]}, {"controller": result["controller"]}, actor)
        return result

    def arm_scope(self, body: ScopeArm, actor: str = "api") -> dict[str, Any]:
        """Arm the scope (:mod:`server.service.scope`), replacing an idle arm."""
        with self.audited("arm scope", actor, body.model_dump()):
            before = self.scope.state()["settings"]
            result = self.scope.arm(body)
        self.audit("arm scope", before, body.model_dump(), actor)
        return result

    def disarm_scope(self, actor: str = "api") -> dict[str, Any]:
        before = self.scope.state()["settings"]
        result = self.scope.disarm()
        self.audit("disarm scope", before, None, actor)
        return result

    def save_config(self, body: ConfigSave, actor: str = "api") -> dict[str, Any]:
        """Write the configuration in force beside the start-up file (:mod:`server.service.config_save`)."""
        with self.audited("save config", actor, body.model_dump()):
            answers = {spec.name: self.call(GetGains(spec.name)) for spec in REGISTRY}
            active = str(next(iter(answers.values()))["active"])
            tick = max(int(str(a["applied_tick"])) for a in answers.values())
            gains = {name: _gains(a) for name, a in answers.items()}
            result = save_config(self.config_path, gains, active, body.file_name, tick)
        self.audit(f"save config {result['file_name']}", None, result, actor)
        return result

    def machine_status(self) -> dict[str, Any]:
        """The machine's status from the loop's shared snapshot (no round trip through the loop)."""
        return self.view.machine_status()

    def loop_stats(self) -> dict[str, Any]:
        """Loop figures over the last 5 s of ring rows (cached briefly); counters always fresh."""
        return self.view.loop_stats()

    def bus_stats(self, status: dict[str, Any]) -> dict[str, Any]:
        """The CANopen HAL's counters (see :meth:`server.service.loop_view.LoopView.bus_stats`)."""
        return self.view.bus_stats(status)

    def latest(self) -> np.ndarray:
        """The newest trace row; refused (unavailable) before the first."""
        return self.view.latest()


def _gains(result: Result) -> Mapping[str, JsonValue]:
    """The ``gains`` of a gains answer (name → values)."""
    gains = result["gains"]
    assert isinstance(gains, Mapping)
    return gains


def _tuple(values: list[float] | None) -> tuple[float, float, float] | None:
    return None if values is None else (values[0], values[1], values[2])
