"""What every console shows of programs and the scope (operators and watchers alike): the newest
programs with their progress and error maxima, a chart of the newest program's per-cycle max
tracking and synchronisation error (repeatability and warm-up drift across cycles), and the
newest captures with why they triggered and a CSV link.  Written by the publisher thread, once a
second, and only when something changed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from server.console.shared import _cell, _micrometres

PROGRAM_ROWS = 5
"""Programs listed (newest first)."""
CAPTURE_ROWS = 6
"""Captures listed (newest first)."""


def programs_markdown(programs: list[dict[str, Any]]) -> str:
    """Programs, newest first: name, state, cycles done of total and progress, the maxima so far."""
    if not programs:
        return "No programs yet (`POST /api/programs`)."
    lines = ["| run | name | state | cycles | max e [µm] | max e_s [µm] |", "|---|---|---|---|---|---|"]
    for program in programs:
        summary = program.get("summary") or {}
        progress = float(program.get("progress") or 0.0)
        cycles = f"{program.get('cycles_done', 0)} / {program.get('cycles', '?')} ({100 * progress:.0f} %)"
        lines.append(
            f"| {program['id']} | {_cell(program.get('name') or '–')} | {_cell(program.get('state'))} | {cycles} "
            f"| {_micrometres(summary.get('max_tracking_error_mm'))} "
            f"| {_micrometres(summary.get('max_sync_error_mm'))} |"
        )
    return "\n".join(lines)


def captures_markdown(captures: list[dict[str, Any]]) -> str:
    """Captures, newest first: what triggered, how many rows around the trigger, a CSV link."""
    if not captures:
        return "No captures yet: arm the scope (`POST /api/scope`)."
    lines = ["| capture | trigger | rows before / after | trace |", "|---|---|---|---|"]
    for run in captures:
        m = run.get("metrics") or {}
        rows = f"{m.get('pre_trigger_rows', '–')} / {m.get('post_trigger_rows', '–')}"
        lines.append(
            f"| {run['id']} | {_cell(run.get('message') or '–')} | {rows} | [CSV](/api/captures/{run['id']}.csv) |"
        )
    return "\n".join(lines)


def cycle_series(per_cycle: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cycle numbers and their max tracking and sync errors [µm], for the chart."""
    cycle = np.array([float(c["cycle"]) for c in per_cycle])
    tracking = np.array([1e3 * float(c["max_tracking_error_mm"]) for c in per_cycle])
    sync = np.array([1e3 * float(c["max_sync_error_mm"]) for c in per_cycle])
    return cycle, tracking, sync


class ProgramsView:
    """The shared Programs and Captures folders; :meth:`refresh` from the publisher thread."""

    def __init__(self, gui: Any, programs_order: float, captures_order: float) -> None:
        with gui.add_folder("Programs", expand_by_default=False, order=programs_order):
            self.programs = gui.add_markdown(programs_markdown([]))
            empty = np.zeros(1)
            self.chart = gui.add_uplot(
                data=(empty, empty, empty),
                series=(
                    {"label": "cycle"},
                    {"label": "max e", "stroke": "#1f77b4", "width": 1.5},
                    {"label": "max e_s", "stroke": "#d62728", "width": 1.5},
                ),
                title="newest program: max error per cycle",
                axes=({"label": "cycle"}, {"label": "[µm]"}),
                aspect=2.0,
                scales={"x": {"time": False}},
                visible=False,
            )
        with gui.add_folder("Captures", expand_by_default=False, order=captures_order):
            self.captures = gui.add_markdown(captures_markdown([]))
        self._programs_key: tuple[Any, ...] | None = None
        self._chart_key: tuple[Any, ...] | None = None
        self._captures_key: tuple[Any, ...] | None = None

    def refresh(
        self, programs: list[dict[str, Any]], newest: dict[str, Any] | None, captures: list[dict[str, Any]]
    ) -> None:
        """``programs`` as ``GET /api/programs`` lists them, ``newest`` the newest in full (with
        ``per_cycle``; None: unchanged), ``captures`` as ``GET /api/captures`` does."""
        key = tuple((p["id"], p.get("state"), p.get("cycles_done"), p.get("progress")) for p in programs)
        if key != self._programs_key:
            self._programs_key = key
            self.programs.content = programs_markdown(programs)
        per_cycle = (newest or {}).get("per_cycle") or []
        chart_key = ((newest or {}).get("id"), len(per_cycle))
        if per_cycle and chart_key != self._chart_key:
            self._chart_key = chart_key
            self.chart.data = cycle_series(per_cycle)
            self.chart.visible = True
        capture_key = tuple(c["id"] for c in captures)
        if capture_key != self._captures_key:
            self._captures_key = capture_key
            self.captures.content = captures_markdown(captures)
