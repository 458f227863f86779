"""The operator's controls in the viser GUI, every one going through the service layer.

A callback here does what the matching REST endpoint does, through the same
:class:`server.service.Service` method (so the same validation, safety checks and audit log,
with actor ``console``), and shows the answer: the state badge, a message line, and a
notification to the client that acted when something was refused.  Callbacks run on viser's
thread pool and never touch the loop directly; the service queues every command for the loop.
"""

from __future__ import annotations

import contextlib
import html
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from arcsync_core.registry import CONTROLLER_NAMES, REGISTRY, controller_spec
from arcsync_core.registry.spec import Gain
from server.config import ConsoleConfig
from server.console.tuning_panel import TuningPanel
from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.requests import GainsPatch, IdentifyRequest, JogCommand, MoveCreate, describe_errors
from server.service.service import Service

log = logging.getLogger("arcsync.console")

STATE_COLOURS = {
    "disabled": "#6b7280",
    "enabled": "#15803d",
    "moving": "#1d4ed8",
    "fault": "#b45309",
    "estop": "#b91c1c",
}


def console_gain_groups() -> dict[str, tuple[Gain, ...]]:
    """The gain panel's folders, from the registry: folder title → the per-axis gains its
    controllers declare for the console, in registry order (a gain shared by several, once).

    The (axis × parameter) matrices (adaptation rates, boxes, ε) stay with PATCH /api/gains: nine
    numbers each are more than an operator should retype on a running machine."""
    groups: dict[str, dict[str, Gain]] = {}
    for spec in REGISTRY:
        group = groups.setdefault(spec.console_group, {})
        for gain in spec.console_gains():
            group.setdefault(gain.name, gain)
    return {title: tuple(gains.values()) for title, gains in groups.items()}


JOG_RENEW_HZ = 10.0
"""A held jog button renews the jog this often; the dead-man interval must be longer than 1/this."""
JOG_RELEASE_GUARD_S = 0.15
"""Hold ticks handled this soon after a release [s] are ones sent before it, and are ignored."""


def _family(controller: str) -> str:
    """The gain panel's folder of ``controller``."""
    return controller_spec(controller).console_group


def _console_gain_names(controller: str) -> frozenset[str]:
    """The gains of ``controller`` that its folder shows (a folder may hold more, of its other kinds)."""
    return frozenset(g.name for g in controller_spec(controller).console_gains())


def _step_for(value: float) -> float:
    """An input step two decades below the value, so viser neither rounds it nor steps it coarsely."""
    if not math.isfinite(value) or value == 0.0:
        return 0.001
    return float(10.0 ** (math.floor(math.log10(abs(value))) - 2))


def state_badge_html(state: str, fault: dict[str, Any] | None, controller: str, connected: bool = True) -> str:
    """The big coloured state line at the top of the panel."""
    colour = STATE_COLOURS.get(state, "#6b7280")
    detail = ""
    if fault:
        detail = f"<div style='font-size:0.8em;margin-top:2px'>{html.escape(str(fault.get('message', '')))}</div>"
    hint = {"estop": " — reset, then enable", "fault": " — reset, then enable", "disabled": " — enable to move"}
    return (
        f"<div data-testid='state-badge' data-state='{html.escape(state)}' style='background:{colour};"
        f"color:white;border-radius:6px;padding:6px 10px;font-weight:600;font-family:sans-serif'>"
        f"{html.escape(state.upper())}<span style='font-weight:400'>{html.escape(hint.get(state, ''))}"
        f" · {html.escape(controller.upper())}</span>{detail}</div>"
    )


class Panel:
    """Builds the controls once; :meth:`refresh` brings the displays up to date (publisher thread)."""

    def __init__(self, gui: Any, svc: Service, cfg: ConsoleConfig) -> None:
        self._jog_released_at = -math.inf
        self.gui = gui
        self.svc = svc
        self.cfg = cfg
        limits = svc.cfg.safety
        self._last_runs_key: tuple[Any, ...] | None = None

        self.badge = gui.add_html(state_badge_html("disabled", None, svc.cfg.loop.controller))
        # Always at the top, outside every folder: one click stops everything.
        self.estop = gui.add_button("E-STOP", color="red", icon="hand-stop")
        # On press, like a mushroom button: viser calls a hold callback as soon as the button goes
        # down, where a click waits for the release. The click stays for keyboard activation.
        self.estop.on_hold(self._estop, callback_hz=1.0)
        self.estop.on_click(self._estop)
        self.enable = gui.add_button("Enable", color="green")
        self.enable.on_click(lambda event: self._act(event, "Enable", lambda: svc.command("enable", actor="console")))
        self.disable = gui.add_button("Disable")
        self.disable.on_click(
            lambda event: self._act(event, "Disable", lambda: svc.command("disable", actor="console"))
        )
        self.reset = gui.add_button("Reset")
        self.reset.on_click(lambda event: self._act(event, "Reset", lambda: svc.command("reset", actor="console")))
        self.message = gui.add_markdown("")

        with gui.add_folder("Move"):
            self.targets = [
                gui.add_number(
                    f"target axis {axis} [mm]",
                    initial_value=0.0,
                    step=0.1,
                    min=float(limits.soft_min_mm[axis]),
                    max=float(limits.soft_max_mm[axis]),
                )
                for axis in range(3)
            ]
            self.profile = gui.add_dropdown(
                "profile", ("cycloidal", "trapezoidal", "scurve"), initial_value="cycloidal"
            )
            self.duration = gui.add_number("duration [s]", initial_value=1.0, step=0.1)
            self.go = gui.add_button("Go", color="blue")
            self.go.on_click(lambda event: self._act(event, "Go", self._queue_move))
            self.stop = gui.add_button("Stop")
            self.stop.on_click(lambda event: self._act(event, "Stop", lambda: svc.command("stop", actor="console")))

        with gui.add_folder("Jog (all axes together)", expand_by_default=False):
            self.jog_speed = gui.add_number("jog speed [mm/s]", initial_value=float(cfg.jog_velocity_mm_s), step=0.5)
            self.jog_minus = gui.add_button("Jog −")
            self.jog_plus = gui.add_button("Jog +")
            self.jog_minus.on_hold(lambda event: self._jog(event, -1), callback_hz=JOG_RENEW_HZ)
            self.jog_plus.on_hold(lambda event: self._jog(event, +1), callback_hz=JOG_RENEW_HZ)
            # viser's button sends a click when the pointer is released over it: that is the
            # release, sent at once; the dead-man timeout stays for a pointer that never comes up.
            self.jog_minus.on_click(lambda event: self._jog_release(event))
            self.jog_plus.on_click(lambda event: self._jog_release(event))
            gui.add_markdown(
                f"Hold to move; release stops the axes (and they stop by themselves "
                f"{cfg.jog_deadman_s:g} s after the last hold tick if the release is lost)."
            )

        with gui.add_folder("Gains"):
            self.controller = gui.add_dropdown("controller", CONTROLLER_NAMES, initial_value=svc.cfg.loop.controller)
            self.switch = gui.add_button("Switch controller")
            self.switch.on_click(lambda event: self._act(event, "Switch controller", self._switch_controller))
            self.gain_inputs: dict[str, dict[str, list[Any]]] = {}
            self.gain_groups: dict[str, Any] = {}
            for family, gains in console_gain_groups().items():
                group = gui.add_folder(family)
                self.gain_groups[family] = group
                self.gain_inputs[family] = {}
                with group:
                    for gain in gains:
                        self.gain_inputs[family][gain.name] = [
                            gui.add_number(
                                f"{gain.name}[{axis}]",
                                initial_value=0.0,
                                step=0.001,
                                hint=f"{gain.label}, axis {axis}",
                            )
                            for axis in range(3)
                        ]
            self.apply = gui.add_button("Apply gains", color="blue")
            self.apply.on_click(lambda event: self._act(event, "Apply gains", self._apply_gains))
            self.gains_status = gui.add_markdown("")

        with gui.add_folder("Identification", expand_by_default=False):
            gui.add_markdown(
                "Runs an excitation (back-and-forth across the soft range, about 20 s) and fits "
                "θ1, θ2 and Coulomb friction per axis. Needs enabled and at standstill; Stop or "
                "E-STOP abort it and nothing is applied."
            )
            self.identify_strokes = gui.add_dropdown("strokes", ("2", "4", "6", "8"), initial_value="4")
            self.identify = gui.add_button("Identify", color="violet")
            self.identify.on_click(lambda event: self._act(event, "Identify", self._identify))
            self.identify_progress = gui.add_progress_bar(0.0, visible=False)
            self.identify_status = gui.add_markdown("No identification yet.")
            self.identify_table = gui.add_markdown("")
            self.identify_apply = gui.add_button("Apply identified values", color="blue", disabled=True)
            self.identify_apply.on_click(
                lambda event: self._act(event, "Apply identified values", self._apply_identified)
            )
        self._identify_shown: tuple[Any, ...] | None = None

        self.tuning = TuningPanel(gui, svc, self._act)

        with gui.add_folder("Runs"):
            self.runs = gui.add_markdown("No runs yet.")
        with gui.add_folder("Loop", expand_by_default=False):
            self.loop_md = gui.add_markdown("")
        self.load_gains()

    # ---- actions ------------------------------------------------------------------
    def _act(self, event: Any, what: str, action: Callable[[], Any]) -> None:
        """Run one operator action; say what happened in the message line, and to the client if refused."""
        try:
            action()
        except (ServiceError, ValidationError) as exc:
            self._refused(event, what, _refusal(exc))
        except Exception as exc:  # a console callback must never take the console down
            log.exception("console: %s failed", what)
            self._refused(event, what, repr(exc))
        else:
            self.message.content = f"**{what}**: done"

    def _refused(self, event: Any, what: str, detail: str) -> None:
        self.message.content = f"**{what} refused**: {detail}"
        client = getattr(event, "client", None)
        if client is not None:
            with contextlib.suppress(Exception):
                client.add_notification(f"{what} refused", detail, color="red", auto_close_seconds=8.0)

    def _estop(self, event: Any) -> None:
        with contextlib.suppress(ServiceError):
            if self.svc.machine_status().get("state") == "estop":
                return  # held, or pressed and then clicked: stopped already, nothing more to log
        self._act(event, "E-STOP", lambda: self.svc.command("estop", actor="console"))

    def _queue_move(self) -> None:
        body = MoveCreate(
            targets_mm=[float(t.value) for t in self.targets],
            profile=self.profile.value,
            duration_s=float(self.duration.value),
        )
        result = self.svc.queue_move(body, actor="console")
        self.message.content = f"**Go**: move {result['id']} queued"

    def _jog(self, event: Any, direction: int) -> None:
        # Hold ticks run on viser's thread pool: one sent just before the release may be handled
        # just after it, and must not start the jog again.
        if time.monotonic() - self._jog_released_at < JOG_RELEASE_GUARD_S:
            return
        try:
            body = JogCommand(
                direction=direction, speed_mm_s=float(self.jog_speed.value), hold_s=float(self.cfg.jog_deadman_s)
            )
            self.svc.jog(body, actor="console")
        except (ServiceError, ValidationError) as exc:
            self.message.content = f"**Jog refused**: {_refusal(exc)}"

    def _jog_release(self, event: Any) -> None:
        self._jog_released_at = time.monotonic()
        try:
            self.svc.jog(
                JogCommand(
                    direction=0, speed_mm_s=float(self.cfg.jog_velocity_mm_s), hold_s=float(self.cfg.jog_deadman_s)
                ),
                actor="console",
            )
        except (ServiceError, ValidationError) as exc:
            self.message.content = f"**Jog release refused**: {_refusal(exc)}"

    def _identify(self) -> None:
        body = IdentifyRequest(n_strokes=int(self.identify_strokes.value))
        session = self.svc.identify.start(body, actor="console")
        self.message.content = f"**Identify**: session {session.id} started"
        self.refresh_identify()

    def _apply_identified(self) -> None:
        session = self.svc.identify.current
        if session is None or session.state != "done":
            raise ServiceError(Reason.CONFLICT, "apply: there is no finished identification to apply")
        applied = self.svc.identify.apply(session.id, actor="console")
        self.load_gains()
        self.message.content = (
            f"**Apply identified values**: {', '.join(applied['controllers'])} at tick "
            f"{applied['applied_tick']}; written to {Path(applied['config_path']).name}"
        )
        self.refresh_identify()

    def refresh_identify(self) -> None:
        """Progress and results of the latest identification (publisher thread and actions)."""
        session = self.svc.identify.current
        if session is None:
            return
        key = (session.id, session.state, round(session.progress, 2), session.applied is not None)
        if key == self._identify_shown:
            return
        self._identify_shown = key
        running = session.state not in ("done", "failed", "aborted")
        self.identify_progress.visible = running
        self.identify_progress.value = 100.0 * session.progress
        self.identify.disabled = running
        status = f"Session {session.id}: **{session.state}**"
        if running:
            status += f" · {100 * session.progress:.0f} % of {session.excitation.duration_s:.1f} s"
        if session.message:
            status += f" · {session.message}"
        if session.applied is not None:
            status += f" · applied, saved as `{Path(session.applied['config_path']).name}`"
        self.identify_status.content = status
        self.identify_table.content = identify_markdown(session.result) if session.result else ""
        self.identify_apply.disabled = session.state != "done"

    def _switch_controller(self) -> None:
        result = self.svc.set_controller(self.controller.value, actor="console")
        self.load_gains()
        self.message.content = f"**Switch controller**: {result['controller']} active"

    def _apply_gains(self) -> None:
        current = self.svc.gains()
        kind = str(current["controller"])
        family = _family(kind)
        shown = _console_gain_names(kind)
        changed: dict[str, list[float]] = {}
        for name, inputs in self.gain_inputs[family].items():
            if name not in shown:
                continue
            values = [float(i.value) for i in inputs]
            if values != [float(v) for v in current["gains"][name]]:
                changed[name] = values
        if not changed:
            self.gains_status.content = "Nothing changed: the values shown are in force."
            return
        try:
            result = self.svc.patch_gains(GainsPatch(controller=kind, gains=changed), actor="console")
        except (ServiceError, ValidationError) as exc:
            self.load_gains()  # the inputs show what is in force again, next to why the change was refused
            self.gains_status.content = f"**Refused, nothing applied**: {_refusal(exc)}"
            raise
        self.load_gains()
        self.gains_status.content = (
            f"Applied {', '.join(sorted(changed))} to {kind} at loop tick {result['applied_tick']}."
        )

    def load_gains(self) -> None:
        """Show the active controller's gains in force (and only its group)."""
        try:
            current = self.svc.gains()
        except ServiceError:
            return
        family = _family(str(current["controller"]))
        shown = _console_gain_names(str(current["controller"]))
        for fam, group in self.gain_groups.items():
            group.visible = fam == family
        for name, inputs in self.gain_inputs[family].items():
            for handle in inputs:
                if handle.visible != (name in shown):  # a kind of the folder without this gain
                    handle.visible = name in shown
            if name not in shown:
                continue
            for axis, handle in enumerate(inputs):
                value = float(current["gains"][name][axis])
                handle.step = _step_for(value)
                handle.value = value
        self.controller.value = str(current["controller"])

    # ---- displays (publisher thread) ------------------------------------------------
    def refresh_state(self, state: str, fault: dict[str, Any] | None, controller: str) -> None:
        self.badge.content = state_badge_html(state, fault, controller)

    def refresh_slow(self, loop_stats: dict[str, Any]) -> None:
        self.tuning.refresh()
        self._refresh_loop(loop_stats)

    def _refresh_loop(self, loop_stats: dict[str, Any]) -> None:
        """Runs and loop figures: once a second is plenty."""
        runs = self.svc.storage.list_runs(limit=6, kind="move")
        key = tuple((r["id"], r["state"]) for r in runs)
        if key != self._last_runs_key:
            self._last_runs_key = key
            self.runs.content = runs_markdown(runs)
        self.refresh_identify()
        text = (
            f"rate {loop_stats['rate_hz']:.0f} Hz · p99 period {loop_stats['p99_period_us']:.0f} µs · "
            f"late periods {loop_stats['late_periods']} · controller p99 {loop_stats['p99_compute_us']:.0f} µs · "
            f"real-time {'yes' if loop_stats['realtime'] else 'no'}"
        )
        if self.svc.cfg.hal.kind == "canopen":
            text += "\n\n" + bus_markdown(self.svc.bus_stats(self.svc.machine_status()))
        self.loop_md.content = text


def runs_markdown(runs: list[dict[str, Any]]) -> str:
    """The last runs as a table with their metrics and a CSV link."""
    if not runs:
        return "No runs yet."
    lines = ["| run | move | state | max e [µm] | max e_s [µm] | trace |", "|---|---|---|---|---|---|"]
    for run in runs:
        m = run.get("metrics") or {}
        e = m.get("max_tracking_error_mm")
        es = m.get("max_sync_error_mm")
        lines.append(
            f"| {run['id']} | {run['params'].get('move_id', '–')} | {run['state']} | {_micrometres(e)} "
            f"| {_micrometres(es)} | [CSV](/api/runs/{run['id']}/trace.csv) |"
        )
    return "\n".join(lines)


def bus_markdown(bus: dict[str, Any]) -> str:
    """The CANopen counters an operator watches: late TPDO cycles, heartbeat ages, the last EMCY."""
    ages = " / ".join(f"{1e3 * age:.0f}" for age in bus["heartbeat_age_s"])
    last = html.escape(str(bus.get("last_emcy") or "none"))
    return (
        f"CANopen: late TPDO cycles {bus['late_tpdo_cycles']} of {bus['cycles']} "
        f"(longest run {bus['longest_late_run']}) · heartbeat ages {ages} ms · last EMCY {last}"
    )


def identify_markdown(result: dict[str, Any]) -> str:
    """An identification per axis: estimates ± their 95 % half-intervals (θ in m-units, friction in
    mV), then the paper's K0 and τ and the fit's NRMSE; two narrow tables fit the side panel."""
    lines = ["| axis | θ1 [mV·s²/mm] | θ2 [mV·s/mm] | f₊ [mV] | f₋ [mV] |", "|---|---|---|---|---|"]
    for a in result["axes"]:

        def cell(name: str, a: dict[str, Any] = a) -> str:
            half = 1e3 * (a[f"{name}_ci95"][1] - a[f"{name}_ci95"][0]) / 2
            return f"{1e3 * a[name]:.4g}±{half:.1g}"

        lines.append(
            f"| {a['axis']} | {cell('theta1_v_s2_mm')} | {cell('theta2_v_s_mm')} | "
            f"{cell('coulomb_positive_v')} | {cell('coulomb_negative_v')} |"
        )
    lines += ["", "| axis | K0 [mm/(V·s)] | τ [ms] | NRMSE |", "|---|---|---|---|"]
    for a in result["axes"]:
        lines.append(f"| {a['axis']} | {a['k0_mm_v_s']:.4g} | {1e3 * a['tau_s']:.4g} | {a['nrmse']:.3f} |")
    return "\n".join(lines)


def _micrometres(value_mm: Any) -> str:
    return "–" if value_mm is None else f"{1e3 * float(value_mm):.1f}"


def _refusal(exc: ServiceError | ValidationError) -> str:
    """Why the service or the request model refused: field, value and bound, as REST says it."""
    return exc.detail if isinstance(exc, ServiceError) else describe_errors(exc.errors())
