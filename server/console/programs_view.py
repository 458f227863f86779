"""What every console shows of programs and the scope (operators and watchers alike): the newest
programs with their progress and error maxima, a chart of the newest program's per-cycle max
tracking and synchronisation error (repeatability and warm-up drift across cycles), the newest
captures with why they triggered and a CSV link, and a chart of the newest capture with its
trigger marked (:mod:`server.console.capture_chart`).  Written by the publisher thread, once a
second, and only when something changed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from server.console.capture_chart import CaptureChart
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


CAPTURE_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c")
"""Channel colours (the live plots' axis colours: an event capture's three axes read alike)."""
MARK_COLOUR = "#d62728"


def capture_uplot(chart: CaptureChart) -> dict[str, Any]:
    """``gui.add_uplot`` keyword arguments for a capture chart: x the time from the trigger [ms],
    the trigger mark first (so the channels draw over its horizontal line), then the channels."""
    series = (
        {"label": "t − t_trigger [ms]"},
        {"label": chart.mark_label, "stroke": MARK_COLOUR, "width": 1, "dash": [4, 3]},
        *(
            {"label": label, "stroke": CAPTURE_COLOURS[i % len(CAPTURE_COLOURS)], "width": 1.5}
            for i, label in enumerate(chart.labels)
        ),
    )
    return {
        "data": (chart.t_ms, chart.trigger_mark, *chart.values),
        "series": series,
        "title": chart.title,
        "axes": ({"label": "t − t_trigger [ms]"}, {"label": chart.y_label}),
        "aspect": 1.6,
        "scales": {"x": {"time": False}},
    }


class ProgramsView:
    """The shared Programs and Captures folders; :meth:`refresh` from the publisher thread."""

    def __init__(
        self,
        gui: Any,
        programs_order: float,
        captures_order: float,
        capture_chart_of: Callable[[dict[str, Any]], CaptureChart | None],
    ) -> None:
        """``capture_chart_of``: the chart of a finished capture (a ``GET /api/captures`` entry),
        None if it has nothing to draw; called only when the newest capture changes, as it reads
        the capture's rows."""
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
        self._gui = gui
        with gui.add_folder("Captures", expand_by_default=False, order=captures_order) as self._captures_folder:
            self.captures = gui.add_markdown(captures_markdown([]), order=0.0)
        self._capture_chart_of = capture_chart_of
        self.capture_chart: Any | None = None
        self.capture_chart_id: int | None = None
        self._newest_capture_key: tuple[Any, ...] | None = None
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
        # The newest capture's rows are read only when it changes: a new id, or the same one
        # finished (the scope creates the run before it stores the rows and the metrics).
        newest_key = (captures[0]["id"], captures[0]["state"]) if captures else None
        if newest_key != self._newest_capture_key:
            self._newest_capture_key = newest_key
            if not captures:
                self._show_capture(None)  # every capture deleted (retention): no chart of one gone
            elif captures[0]["state"] == "done":
                self._show_capture(self._capture_chart_of(captures[0]))

    def _show_capture(self, chart: CaptureChart | None) -> None:
        """Replace the capture chart by ``chart`` (None: none).

        A new chart rather than new data: the series differ between captures (one channel, or the
        three axes' errors), and viser sends ``data`` and ``series`` as separate updates, between
        which the browser would hold data and series of different lengths."""
        if self.capture_chart is not None:
            self.capture_chart.remove()
            self.capture_chart, self.capture_chart_id = None, None
        if chart is None:
            return
        with self._captures_folder:
            self.capture_chart = self._gui.add_uplot(**capture_uplot(chart), order=1.0)
        self.capture_chart_id = chart.capture_id
