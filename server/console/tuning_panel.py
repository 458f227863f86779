"""The console's Tuning folder: start a campaign, follow it, see its Pareto plot, apply the best.

Every control goes through the service like REST does (``start_tuning``, ``apply_tuning`` with
actor ``console``): the same validation, the one-at-a-time rule, the standstill check and the
audit.  Applying sets ARC's gains through the gains API and saves the point as a new config
beside the one in use; the observer bandwidth is in that config, not live.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.machine.refusal import Reason
from server.service.errors import ServiceError
from server.service.requests import MAX_TUNING_BUDGET, TuningCreate
from server.service.service import Service

Act = Callable[[Any, str, Callable[[], Any]], None]


def space_files(config_path: Path) -> list[str]:
    """The space files beside the config (``tune-*.yaml``), by name."""
    return sorted(p.name for p in config_path.parent.glob("tune-*.yaml"))


def tuning_markdown(results: dict[str, Any]) -> str:
    """The best point and the held-out figures (max tracking / sync [µm]) as a Markdown table."""
    best = results["best"]
    lines = [f"Best: candidate {best['index']}, objective {best['value']:.4f}", ""]
    lines += ["| gain | value |", "| --- | --- |"]
    lines += [f"| {name} | {value:.4g} |" for name, value in best["point"].items()]
    holdout = results.get("holdout")
    if holdout:
        lines += [
            "",
            "Held out, max tracking / sync [µm]:",
            "",
            "| family | tuned | config | PID |",
            "| --- | --- | --- | --- |",
        ]
        for row in holdout["families"]:

            def cell(f: dict[str, Any]) -> str:
                if not f.get("finite"):
                    return "non-finite"
                return f"{1e3 * f['max_tracking_error_mm']:.1f} / {1e3 * f['max_sync_error_mm']:.1f}"

            lines.append(f"| {row['family']} | {cell(row['tuned'])} | {cell(row['config'])} | {cell(row['pid'])} |")
    return "\n".join(lines)


class TuningPanel:
    """The Tuning folder's controls (built inside the caller's GUI context) and its refresh."""

    def __init__(self, gui: Any, svc: Service, act: Act) -> None:
        self.gui = gui
        self.svc = svc
        self._act = act
        self.current: int | None = None
        self._shown: tuple[Any, ...] | None = None
        with gui.add_folder("Tuning", expand_by_default=False):
            gui.add_markdown(
                "Searches ARC's gains offline on simulated plants (the machine is untouched). "
                "Apply sets them through the gains API at standstill and saves a new config."
            )
            spaces = space_files(svc.config_path) or ["(no tune-*.yaml beside the config)"]
            self.space = gui.add_dropdown("space", tuple(spaces), initial_value=spaces[0])
            self.budget = gui.add_number("budget", 100, min=1, max=MAX_TUNING_BUDGET, step=1)
            self.trials = gui.add_number("trials per family", 20, min=1, max=1000, step=1)
            self.seed = gui.add_number("seed", 0, min=0, max=2**32 - 1, step=1)
            self.start = gui.add_button("Start tuning", color="violet")
            self.start.on_click(lambda event: self._act(event, "Start tuning", self._start))
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.status = gui.add_markdown("No campaign yet.")
            self.table = gui.add_markdown("")
            self.figure = gui.add_image(_blank(), label="Pareto: max tracking vs max sync", visible=False)
            self.apply = gui.add_button("Apply best point", color="blue", disabled=True)
            self.apply.on_click(lambda event: self._act(event, "Apply best point", self._apply))

    def _start(self) -> None:
        body = TuningCreate(  # a ValidationError is shown by the caller, field by field
            space=str(self.space.value),
            budget=int(self.budget.value),
            trials=int(self.trials.value),
            seed=int(self.seed.value),
            workers=1,
        )
        started = self.svc.start_tuning(body, actor="console")
        self.current = int(started["id"])
        self.refresh()

    def _apply(self) -> None:
        if self.current is None:
            raise ServiceError(Reason.CONFLICT, "apply: no campaign started from this console")
        applied = self.svc.apply_tuning(self.current, actor="console")
        self.status.content += (
            f" · applied at tick {applied['applied_tick']}, saved as `{Path(applied['config_path']).name}`"
        )

    def refresh(self) -> None:
        """Progress and results of the campaign this console started (publisher thread)."""
        if self.current is None:
            return
        found = self.svc.tuning.get(self.current)
        if found is None:
            return
        key = (found.id, found.state, round(found.progress, 2))
        if key == self._shown:
            return
        self._shown = key
        running = found.state == "running"
        self.progress.visible = running
        self.progress.value = 100.0 * found.progress
        self.start.disabled = running
        status = f"Campaign {found.id}: **{found.state}** · {100 * found.progress:.0f} % of {found.budget}"
        if found.message:
            status += f" · {found.message}"
        self.status.content = status
        done = found.state == "done" and bool(found.results)
        self.apply.disabled = not done
        if done and found.results is not None:
            self.table.content = tuning_markdown(found.results)
            figure = found.results.get("figure")
            if figure and Path(figure).is_file():
                with contextlib.suppress(Exception):
                    import matplotlib.image

                    self.figure.image = (255 * matplotlib.image.imread(figure)[..., :3]).astype("uint8")
                    self.figure.visible = True


def _blank() -> Any:
    import numpy as np

    return np.zeros((4, 4, 3), dtype=np.uint8)
