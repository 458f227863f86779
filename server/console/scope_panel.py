"""The Scope and Program folders of one operator's panel: arm a capture as ``POST /api/scope``
does (the same request model and service call, audited as ``console``), disarm it, and stop or
abort the program under way.  What was captured, and every program's progress, are shared
displays (:mod:`server.console.programs_view`) that watchers see too.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from server.console.inputs import format_number, parse_number
from server.machine.trace import TRACE_COLUMNS
from server.service.requests import ScopeArm
from server.service.service import Service

Act = Callable[[Any, str, Callable[[], object]], None]
"""The panel's action runner: ``act(event, what, action)``."""


class ScopePanel:
    """Built inside the panel's Scope folder."""

    def __init__(self, gui: Any, svc: Service, act: Act) -> None:
        self.svc = svc
        defaults = ScopeArm()
        self.trigger = gui.add_dropdown(
            "trigger", ("level", "move_start", "trip", "estop"), initial_value=defaults.trigger
        )
        self.channel = gui.add_dropdown("channel", TRACE_COLUMNS, initial_value="tracking_error_mm_0")
        self.level = gui.add_text("level (channel's unit)", initial_value="0.01", hint="e.g. 0.01 mm = 10 µm")
        self.edge = gui.add_dropdown("edge", ("rising", "falling", "either"), initial_value=defaults.edge)
        self.pre = gui.add_text("pre-trigger [s]", initial_value=format_number(defaults.pre_trigger_s))
        self.post = gui.add_text("post-trigger [s]", initial_value=format_number(defaults.post_trigger_s))
        self.mode = gui.add_dropdown("mode", ("single", "repeat"), initial_value=defaults.mode)
        self.arm = gui.add_button("Arm scope", color="blue")
        self.arm.on_click(lambda event: act(event, "Arm scope", self._arm))
        self.disarm = gui.add_button("Disarm scope")
        self.disarm.on_click(lambda event: act(event, "Disarm scope", self._disarm))

    def request(self) -> ScopeArm:
        """The arm request as typed (numbers read as typed; the model checks their bounds)."""
        level_trigger = self.trigger.value == "level"
        return ScopeArm(
            trigger=self.trigger.value,
            channel=self.channel.value if level_trigger else None,
            level=parse_number(self.level.label, str(self.level.value)) if level_trigger else None,
            edge=self.edge.value,
            pre_trigger_s=parse_number(self.pre.label, str(self.pre.value)),
            post_trigger_s=parse_number(self.post.label, str(self.post.value)),
            mode=self.mode.value,
        )

    def _arm(self) -> str:
        self.svc.arm_scope(self.request(), actor="console")
        what = f"{self.channel.value} {self.edge.value} through {self.level.value}"
        return f"Arm scope: armed on {what if self.trigger.value == 'level' else self.trigger.value}"

    def _disarm(self) -> str:
        self.svc.disarm_scope(actor="console")
        return "Disarm scope: disarmed"


class ProgramControls:
    """Stop (after the cycle under way) and Abort (now) of the newest running program."""

    def __init__(self, gui: Any, svc: Service, act: Act) -> None:
        self.svc = svc
        gui.add_markdown("The newest running program (progress and per-cycle errors: the Programs folder below).")
        self.stop = gui.add_button("Stop program (after this cycle)")
        self.stop.on_click(lambda event: act(event, "Stop program", lambda: self._end("stop")))
        self.abort = gui.add_button("Abort program", color="red")
        self.abort.on_click(lambda event: act(event, "Abort program", lambda: self._end("abort")))

    def _end(self, how: str) -> str:
        running = [p for p in self.svc.programs.recent(20) if p.get("state") == "running"]
        if not running:
            return f"{how.capitalize()} program: no program is running"
        program_id = int(running[0]["id"])
        if how == "stop":
            self.svc.programs.stop(program_id, actor="console")
        else:
            self.svc.programs.abort(program_id, actor="console")
        return f"{how.capitalize()} program: program {program_id} {'stopping' if how == 'stop' else 'aborted'}"
