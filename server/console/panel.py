"""One operator's controls in the viser GUI, built per client: each browser types in its own fields.

A :class:`Panel` is built in viser's per-client GUI (``ClientHandle.gui``) when a browser that
holds the token connects, and dies with its connection; a watcher gets none.  A callback here
does what the matching REST endpoint does, through the same :class:`server.service.Service`
method (so the same validation, safety checks and audit log, with actor ``console``), and
answers in this client's message line (and a notification when refused).  What is shared by all
consoles (state, plots, runs, notifications of trips) is in :mod:`server.console.shared` and
:mod:`server.console.console`.  Callbacks run on viser's thread pool and never touch the loop.

Numbers are text fields read by :mod:`server.console.inputs`: what is applied is what was
typed, or it is refused with the server's message; never clamped.
"""

from __future__ import annotations

import contextlib
import html
import logging
import math
import time
from collections.abc import Callable
from typing import Any

from pydantic import ValidationError

from arcsync_core.registry import CONTROLLER_NAMES
from server.config import ConsoleConfig
from server.console.gains import GainFields, console_gain_groups, family_of
from server.console.identify_view import IdentifyView
from server.console.inputs import format_number, parse_number
from server.console.queue_view import QueueView
from server.console.scope_panel import ProgramControls, ScopePanel
from server.console.tuning_panel import TuningPanel
from server.service.errors import ServiceError
from server.service.requests import ConfigSave, JogCommand, MoveCreate, describe_errors
from server.service.service import Service

log = logging.getLogger("arcsync.console")

JOG_RENEW_HZ = 10.0
"""A held jog button renews the jog this often; the dead-man interval must be longer than 1/this."""
JOG_RELEASE_GUARD_S = 0.15
"""Hold ticks handled this soon after a release [s] are ones sent before it, and are ignored."""
MESSAGE_TTL_S = 20.0
"""A message line older than this is cleared [s]: a stale "done" must not read as news."""
MESSAGE_COLOURS = {"ok": "#166534", "refused": "#b91c1c", "info": "#374151"}

ORDER = {"estop": 10.0, "enable": 11.0, "disable": 12.0, "reset": 13.0, "message": 14.0, "you": 15.0}
ORDER.update({"move": 20.0, "queue": 25.0, "jog": 30.0, "gains": 40.0, "identify": 50.0})
ORDER.update({"scope": 55.0, "program": 56.0})
"""Where this client's controls sit among the shared displays (see :data:`server.console.shared.ORDER`)."""


def message_html(text: str, level: str, stamp_s: float | None) -> str:
    """The message line: always two lines tall (so what is below never moves), newest message only."""
    colour = MESSAGE_COLOURS.get(level, MESSAGE_COLOURS["info"])
    when = time.strftime("%H:%M:%S ", time.localtime(stamp_s)) if stamp_s is not None and text else ""
    return (
        f"<div data-testid='message' data-level='{html.escape(level)}' style='height:2.8em;overflow:hidden;"
        f"font-size:0.85em;line-height:1.4em;color:{colour};display:-webkit-box;-webkit-line-clamp:2;"
        f"-webkit-box-orient:vertical' title='{html.escape(text)}'>{html.escape(when + text) or '&nbsp;'}</div>"
    )


class Panel:
    """One operator's controls; ``on_applied`` tells the console that gains or the controller changed
    (every operator's fields then show what is in force)."""

    def __init__(self, gui: Any, client: Any, svc: Service, cfg: ConsoleConfig, on_applied: Callable[[], None]) -> None:
        self.gui = gui
        self.client = client
        self.svc = svc
        self.cfg = cfg
        self._on_applied = on_applied
        self._jog_released_at = -math.inf
        self._message_at: float | None = None

        # Always at the top, outside every folder: one click stops everything.
        self.estop = gui.add_button("E-STOP", color="red", icon="hand-stop", order=ORDER["estop"])
        # On press, like a mushroom button: viser calls a hold callback as soon as the button goes
        # down, where a click waits for the release. The click stays for keyboard activation.
        self.estop.on_hold(self._estop, callback_hz=1.0)
        self.estop.on_click(self._estop)
        self.enable = gui.add_button("Enable", color="green", order=ORDER["enable"])
        self.enable.on_click(lambda event: self._act(event, "Enable", lambda: svc.command("enable", actor="console")))
        self.disable = gui.add_button("Disable", order=ORDER["disable"])
        self.disable.on_click(lambda event: self._act(event, "Disable", self._disable))
        self.reset = gui.add_button("Reset", order=ORDER["reset"])
        self.reset.on_click(lambda event: self._act(event, "Reset", lambda: svc.command("reset", actor="console")))
        self.message = gui.add_html(message_html("", "info", None), order=ORDER["message"])
        gui.add_markdown(f"You are console #{client.client_id} (operator).", order=ORDER["you"])

        limits = svc.cfg.safety
        with gui.add_folder("Move", order=ORDER["move"]):
            self.targets = [
                gui.add_text(
                    f"target axis {axis} [mm]",
                    initial_value="0",
                    hint=f"soft limits {limits.soft_min_mm[axis]:g} … {limits.soft_max_mm[axis]:g} mm",
                )
                for axis in range(3)
            ]
            self.profile = gui.add_dropdown(
                "profile", ("cycloidal", "trapezoidal", "scurve"), initial_value="cycloidal"
            )
            self.duration = gui.add_text("duration [s]", initial_value="1")
            self.go = gui.add_button("Go", color="blue")
            self.go.on_click(lambda event: self._act(event, "Go", self._queue_move))
            self.stop = gui.add_button("Stop")
            self.stop.on_click(lambda event: self._act(event, "Stop", lambda: svc.command("stop", actor="console")))

        queue_folder = gui.add_folder("Queue", order=ORDER["queue"])
        self.queue = QueueView(gui, queue_folder, svc, self._act)

        with gui.add_folder("Jog (all axes together)", expand_by_default=False, order=ORDER["jog"]):
            self.jog_speed = gui.add_text("jog speed [mm/s]", initial_value=format_number(cfg.jog_velocity_mm_s))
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

        with gui.add_folder("Gains", order=ORDER["gains"]):
            self.controller = gui.add_dropdown("controller", CONTROLLER_NAMES, initial_value=svc.cfg.loop.controller)
            self.switch = gui.add_button("Switch controller")
            self.switch.on_click(lambda event: self._act(event, "Switch controller", self._switch_controller))
            self.gains = GainFields(gui, console_gain_groups())
            self.apply = gui.add_button("Apply gains", color="blue")
            self.apply.on_click(lambda event: self._act(event, "Apply gains", self._apply_gains))
            self.gains_status = gui.add_markdown("")
            # POST /api/config/save: the gains, limits and estimator in force, to a new file.
            self.save_name = gui.add_text(
                "save as (.yaml, blank: dated name)", initial_value="", hint="a plain name, written beside the config"
            )
            self.save = gui.add_button("Save config", icon="device-floppy")
            self.save.on_click(lambda event: self._act(event, "Save config", self._save_config))
            self.saved = gui.add_markdown("")

        with gui.add_folder("Identification", expand_by_default=False, order=ORDER["identify"]):
            self.identify = IdentifyView(gui, svc, self._act, self.load_gains)
        with gui.add_folder("Scope", expand_by_default=False, order=ORDER["scope"]):
            self.scope = ScopePanel(gui, svc, self._act)
        with gui.add_folder("Program", expand_by_default=False, order=ORDER["program"]):
            self.program = ProgramControls(gui, svc, self._act)
        # The tuning helper's folder (merged from main as it is): per operator, a campaign is a write.
        self.tuning = TuningPanel(gui, svc, self._act)
        self.load_gains()

    def add_freeze(self, gui: Any) -> None:
        """The plots' freeze checkbox, placed by the console in the shared plot tab."""
        self._freeze = gui.add_checkbox("freeze plots (all consoles)", initial_value=False, order=0.5)

    @property
    def freeze_plots(self) -> bool:
        """Whether this operator froze the (shared) plots."""
        freeze = getattr(self, "_freeze", None)
        return bool(freeze is not None and freeze.value)

    # ---- actions ------------------------------------------------------------------
    def say(self, text: str, level: str = "info") -> None:
        """Replace this client's message line (one message, stamped; cleared after :data:`MESSAGE_TTL_S`)."""
        self._message_at = time.time() if text else None
        self.message.content = message_html(text, level, self._message_at)

    def expire_message(self, now_s: float) -> None:
        """Clear a message older than :data:`MESSAGE_TTL_S` (publisher thread)."""
        if self._message_at is not None and now_s - self._message_at > MESSAGE_TTL_S:
            self.say("")

    def _act(self, event: Any, what: str, action: Callable[[], object]) -> None:
        """Run one operator action; its own message (or "done") in the message line, a refusal also
        as a notification to this client."""
        try:
            said = action()
        except (ServiceError, ValidationError) as exc:
            self._refused(what, refusal_text(exc))
        except Exception as exc:  # a console callback must never take the console down
            log.exception("console: %s failed", what)
            self._refused(what, repr(exc))
        else:
            self.say(said if isinstance(said, str) else f"{what}: done", "ok")

    def _refused(self, what: str, detail: str) -> None:
        self.say(f"{what} refused: {detail}", "refused")
        with contextlib.suppress(Exception):
            self.client.add_notification(f"{what} refused", detail, color="red", auto_close_seconds=8.0)

    def _estop(self, event: Any) -> None:
        with contextlib.suppress(ServiceError):
            if self.svc.machine_status().get("state") == "estop":
                return  # held, or pressed and then clicked: stopped already, nothing more to log
        self._act(event, "E-STOP", lambda: self.svc.command("estop", actor="console"))

    def _disable(self) -> str | None:
        if self.svc.machine_status().get("state") != "moving":
            self.svc.command("disable", actor="console")
            return None
        self.confirm(
            "Disable while moving?",
            "The axes are moving: Disable removes the drives' torque now and they coast. Stop brakes "
            "them to rest first.",
            "Disable now",
            lambda: self._act(None, "Disable", lambda: self.svc.command("disable", actor="console")),
        )
        return "Disable: waiting for your confirmation"

    def confirm(self, title: str, text: str, yes: str, then: Callable[[], None]) -> None:
        """A modal on this client only: ``then`` runs on ``yes``; Cancel does nothing."""
        with self.gui.add_modal(title) as modal:
            self.gui.add_markdown(text)
            go = self.gui.add_button(yes, color="red")
            cancel = self.gui.add_button("Cancel")

        def run(_: Any) -> None:
            modal.close()
            then()

        def cancelled(_: Any) -> None:
            modal.close()
            self.say(f"{title} cancelled: nothing done")

        go.on_click(run)
        cancel.on_click(cancelled)

    def _queue_move(self) -> str:
        targets = [parse_number(t.label, str(t.value)) for t in self.targets]
        duration = parse_number(self.duration.label, str(self.duration.value))
        body = MoveCreate(targets_mm=targets, profile=self.profile.value, duration_s=duration)
        result = self.svc.queue_move(body, actor="console")
        self.queue.refresh()  # this operator's Go shows in the queue at once
        return f"Go: move {result['id']} queued"

    def _jog(self, event: Any, direction: int) -> None:
        # Hold ticks run on viser's thread pool: one sent just before the release may be handled
        # just after it, and must not start the jog again.
        if time.monotonic() - self._jog_released_at < JOG_RELEASE_GUARD_S:
            return
        try:
            speed = parse_number(self.jog_speed.label, str(self.jog_speed.value))
            body = JogCommand(direction=direction, speed_mm_s=speed, hold_s=float(self.cfg.jog_deadman_s))
            self.svc.jog(body, actor="console")
        except (ServiceError, ValidationError) as exc:
            self.say(f"Jog refused: {refusal_text(exc)}", "refused")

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
            self.say(f"Jog release refused: {refusal_text(exc)}", "refused")

    def _switch_controller(self) -> str:
        try:
            result = self.svc.set_controller(self.controller.value, actor="console")
        finally:
            self._on_applied()  # refused or not, every console shows the controller in force
        return f"Switch controller: {result['controller']} active"

    def _apply_gains(self) -> str | None:
        current = self.svc.gains()
        kind = str(current["controller"])
        try:
            changed = self.gains.changed(kind, current["gains"])
        except ServiceError:
            self.gains_status.content = "Refused, nothing applied (see the message line)."
            raise
        if not changed:
            self.gains_status.content = "Nothing changed: the values shown are in force."
            return "Apply gains: nothing changed"
        large = self.gains.large_changes(changed, current["gains"])
        if large:
            self.confirm(
                "Apply large gain changes?",
                "These change by more than the console's confirmation factor:\n\n" + large,
                "Apply",
                lambda: self._act(None, "Apply gains", lambda: self._patch(kind, changed)),
            )
            return "Apply gains: waiting for your confirmation"
        return self._patch(kind, changed)

    def _patch(self, kind: str, changed: dict[str, list[float]]) -> str:
        try:
            result = self.gains.patch(self.svc, kind, changed)
        except (ServiceError, ValidationError) as exc:
            self._on_applied()  # the inputs show what is in force again, next to why it was refused
            self.gains_status.content = f"**Refused, nothing applied**: {refusal_text(exc)}"
            raise
        self._on_applied()
        self.gains_status.content = (
            f"Applied {', '.join(sorted(changed))} to {kind} at loop tick {result['applied_tick']}."
        )
        return f"Apply gains: {', '.join(sorted(changed))} in force"

    def _save_config(self) -> str:
        name = str(self.save_name.value).strip()
        result = self.svc.save_config(ConfigSave(file_name=name or None), actor="console")
        note = f" (not saved: {', '.join(result['not_saved'])})" if result.get("not_saved") else ""
        self.saved.content = f"Saved as `{result['file_name']}`{note}"
        return f"Save config: saved as {result['file_name']}"

    def load_gains(self) -> None:
        """Show the active controller and its gains in force (and only its folder)."""
        try:
            current = self.svc.gains()
        except ServiceError:
            return
        self.gains.show(str(current["controller"]), current["gains"])
        self.controller.value = str(current["controller"])

    # ---- displays (publisher thread) ------------------------------------------------
    def refresh(self, now_s: float) -> None:
        """What changes on its own: the identification's progress, the queue, the message's age."""
        self.identify.refresh()
        self.tuning.refresh()
        self.queue.refresh()
        self.expire_message(now_s)


def refusal_text(exc: ServiceError | ValidationError) -> str:
    """Why the service or the request model refused: field, value and bound, as REST says it."""
    return exc.detail if isinstance(exc, ServiceError) else describe_errors(exc.errors())


__all__ = ["Panel", "family_of", "refusal_text"]
