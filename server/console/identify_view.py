"""The Identification folder of one operator's panel: start an excitation, follow it, apply its fit."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.requests import IdentifyRequest
from server.service.service import Service

Act = Callable[[Any, str, Callable[[], object]], None]
"""The panel's action runner: ``act(event, what, action)``."""


class IdentifyView:
    """Built inside the panel's Identification folder; :meth:`refresh` follows the latest session."""

    def __init__(self, gui: Any, svc: Service, act: Act, load_gains: Callable[[], None]) -> None:
        self.svc = svc
        self._load_gains = load_gains
        self._shown: tuple[Any, ...] | None = None
        gui.add_markdown(
            "Runs an excitation (back-and-forth across the soft range, about 20 s) and fits "
            "θ1, θ2 and Coulomb friction per axis. Needs enabled and at standstill; Stop or "
            "E-STOP abort it and nothing is applied."
        )
        self.strokes = gui.add_dropdown("strokes", ("2", "4", "6", "8"), initial_value="4")
        self.start = gui.add_button("Identify", color="violet")
        self.start.on_click(lambda event: act(event, "Identify", self._identify))
        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.status = gui.add_markdown("No identification yet.")
        self.table = gui.add_markdown("")
        self.apply = gui.add_button("Apply identified values", color="blue", disabled=True)
        self.apply.on_click(lambda event: act(event, "Apply identified values", self._apply_identified))

    def _identify(self) -> str:
        session = self.svc.identify.start(IdentifyRequest(n_strokes=int(self.strokes.value)), actor="console")
        self.refresh()
        return f"Identify: session {session.id} started"

    def _apply_identified(self) -> str:
        session = self.svc.identify.current
        if session is None or session.state != "done":
            raise ServiceError(Reason.CONFLICT, "apply: there is no finished identification to apply")
        applied = self.svc.identify.apply(session.id, actor="console")
        self._load_gains()
        self.refresh()
        return (
            f"Apply identified values: {', '.join(applied['controllers'])} at tick "
            f"{applied['applied_tick']}; written to {Path(applied['config_path']).name}"
        )

    def refresh(self) -> None:
        """Progress and results of the latest identification (publisher thread and actions)."""
        session = self.svc.identify.current
        if session is None:
            return
        key = (session.id, session.state, round(session.progress, 2), session.applied is not None)
        if key == self._shown:
            return
        self._shown = key
        running = session.state not in ("done", "failed", "aborted")
        self.progress.visible = running
        self.progress.value = 100.0 * session.progress
        self.start.disabled = running
        status = f"Session {session.id}: **{session.state}**"
        if running:
            status += f" · {100 * session.progress:.0f} % of {session.excitation.duration_s:.1f} s"
        if session.message:
            status += f" · {session.message}"
        if session.applied is not None:
            status += f" · applied, saved as `{Path(session.applied['config_path']).name}`"
        self.status.content = status
        self.table.content = identify_markdown(session.result) if session.result else ""
        self.apply.disabled = session.state != "done"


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
