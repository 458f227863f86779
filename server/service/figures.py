"""The paper's figures as PNG files, drawn from :class:`~arcsync_core.simulate.SimResult` traces.

One call, :func:`write_figures`, writes every figure that the given results support:

- ``<name>_errors.png`` (paper Fig. 7/8): tracking and synchronisation error [mm] per axis vs
  time [s], trial 0.
- ``control_effort.png`` (Fig. 9): command [V] per axis vs time [s], one panel per controller.
- ``<name>_estimates.png`` (Fig. 5/6, adaptive controllers only): the nine estimates vs time,
  rows = axes, columns = θ1 [V·s²/mm], θ2 [V·s/mm], d [V], trial 0, with the box if given.
- ``<name>_trials.png`` (Fig. 10): every recorded trial overlaid, with the paper's spec
  (±0.4 mm tracking, ±0.2 mm sync) and our goal (±0.06 mm, ±0.03 mm) as dashed lines.

Figures are built with :class:`matplotlib.figure.Figure` directly rather than through pyplot,
so nothing touches pyplot's global figure registry or a GUI backend: this runs in server worker
threads, and an unregistered figure cannot pile up in a registry that only plt.close() empties.
The Agg canvas is attached explicitly so that rendering never depends on the process-wide
backend setting (no ``matplotlib.use`` needed, and no display is ever opened).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from arcsync_core.gain_ranges import PARAMETER_UNITS
from arcsync_core.simulate import SimResult

FloatArray = NDArray[np.float64]
Box = tuple[FloatArray, FloatArray]

DPI = 110
AXIS_NAMES = ("X", "Y", "Z")
# Fixed per-axis colours so that an axis looks the same in every figure.
AXIS_COLOURS = ("tab:blue", "tab:orange", "tab:green")
# Column order matches the estimates' last dimension: (θ1, θ2, d).
PARAMETER_SYMBOLS = ("θ1", "θ2", "d")
DISPLAY_NAMES = {"pid": "PID", "ac": "AC", "arc": "ARC"}

# Bounds drawn on the trial-overlay figure [mm]: the paper's specification and our goal.
SPEC_TRACKING_MM = 0.4
SPEC_SYNC_MM = 0.2
GOAL_TRACKING_MM = 0.06
GOAL_SYNC_MM = 0.03

_UNSAFE_FILENAME = re.compile(r"[^A-Za-z0-9_-]+")


def write_figures(
    results: Mapping[str, SimResult],
    out_dir: Path,
    *,
    boxes: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> list[Path]:
    """Write the figures for one or more controllers' results into out_dir (created if missing);
    return the paths written.

    ``results`` maps a controller name ("pid", "ac", "arc") to its result; every figure that a
    result's traces support is written (estimates only where ``traces.estimates`` is not None,
    trial-0 figures only where at least one trial was recorded).  ``boxes`` maps a controller
    name to its projection box ``(theta_min, theta_max)``, each shape (3, 3) [axis, parameter]
    in the estimates' units (θ1 V·s²/mm, θ2 V·s/mm, d V); it is drawn on the estimate figures.
    Paths are returned in the order written; file names are the controller names made safe.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    boxes = boxes or {}
    written: list[Path] = []
    for name, result in results.items():
        traces = result.traces
        if traces.tracking_error_mm.shape[0] == 0:
            # record_trials=0: metrics only, nothing to draw for this controller.
            continue
        stem = _file_stem(name)
        written.append(_save(_errors_figure(name, result), out_dir / f"{stem}_errors.png"))
        if traces.estimates is not None:
            fig = _estimates_figure(name, traces.time_s, traces.estimates[0], boxes.get(name))
            written.append(_save(fig, out_dir / f"{stem}_estimates.png"))
        written.append(_save(_trials_figure(name, result), out_dir / f"{stem}_trials.png"))
    recorded = {name: r for name, r in results.items() if r.traces.command_v.shape[0] > 0}
    if recorded:
        written.append(_save(_effort_figure(recorded), out_dir / "control_effort.png"))
    return written


def _display(name: str) -> str:
    return DISPLAY_NAMES.get(name, name)


def _file_stem(name: str) -> str:
    # Names may come from a request: keep them from escaping out_dir ("../") or holding
    # characters that some file systems reject.
    stem = _UNSAFE_FILENAME.sub("_", name).strip("_")
    return stem or "controller"


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    # Not registered with pyplot, so there is no plt.close(); clearing drops the artists (and
    # their copies of the traces) now instead of whenever the garbage collector gets to them.
    fig.clear()
    return path


def _axis_handles(linewidth: float = 1.5) -> list[Line2D]:
    """Legend entries for the three axes, drawn thicker than the data so they read at legend size."""
    return [Line2D([], [], color=AXIS_COLOURS[i], linewidth=linewidth, label=AXIS_NAMES[i]) for i in range(3)]


def _figure_legend(fig: Figure, handles: Sequence[Line2D]) -> None:
    # Below the panels rather than inside one: the traces fill the panels edge to edge, and an
    # in-panel legend would hide data or the bound lines whose margin the figure is there to show.
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize="small")


def _time_limits(ax: Axes, time_s: FloatArray) -> None:
    # Pin the full run: autoscaling drops NaN/inf samples, so a run that blew up would otherwise
    # look like a shorter, healthy one.
    if time_s.size > 1:
        ax.set_xlim(float(time_s[0]), float(time_s[-1]))


def _nonfinite_note(time_s: FloatArray, *arrays: FloatArray) -> str:
    """A title suffix naming the first time [s] at which any of ``arrays`` is NaN/inf, else "".

    Each array has time first: shape (K, ...) with ``time_s`` shape (K,).
    """
    first: float | None = None
    for values in arrays:
        bad = ~np.isfinite(values.reshape(values.shape[0], -1)).all(axis=1)
        if bad.any():
            t = float(time_s[int(np.argmax(bad))])
            first = t if first is None else min(first, t)
    return "" if first is None else f" — non-finite from t = {first:.3g} s (not drawn)"


def _plot_axes(ax: Axes, time_s: FloatArray, values: FloatArray, *, linewidth: float = 1.0) -> None:
    """Three lines, one per axis: ``values`` shape (K, 3) against ``time_s`` shape (K,); legend via _axis_handles."""
    for axis in range(3):
        ax.plot(time_s, values[:, axis], color=AXIS_COLOURS[axis], linewidth=linewidth)


def _errors_figure(name: str, result: SimResult) -> Figure:
    """Fig. 7/8: tracking (top) and sync (bottom) error [mm] of trial 0 vs time [s]."""
    traces = result.traces
    fig = _new_figure(8.0, 6.0)
    top, bottom = fig.subplots(2, 1, sharex=True)
    _plot_axes(top, traces.time_s, traces.tracking_error_mm[0])
    _plot_axes(bottom, traces.time_s, traces.sync_error_mm[0])
    top.set_ylabel("tracking error e [mm]")
    bottom.set_ylabel("sync error es [mm]")
    bottom.set_xlabel("time [s]")
    for ax in (top, bottom):
        ax.axhline(0.0, color="0.6", linewidth=0.6)
        ax.grid(True, alpha=0.3)
        _time_limits(ax, traces.time_s)
    _figure_legend(fig, _axis_handles())
    note = _nonfinite_note(traces.time_s, traces.tracking_error_mm[0], traces.sync_error_mm[0])
    fig.suptitle(f"{_display(name)}: tracking and synchronisation errors, trial 0{note}")
    return fig


def _effort_figure(results: Mapping[str, SimResult]) -> Figure:
    """Fig. 9: command [V] of trial 0 per axis vs time [s], one panel per controller, shared V scale."""
    n = len(results)
    fig = _new_figure(4.5 * n + 1.0, 4.0)
    # squeeze=False keeps a 2-D array of Axes even for one controller.
    panels = fig.subplots(1, n, sharey=True, squeeze=False)[0]
    for ax, (name, result) in zip(panels, results.items(), strict=True):
        traces = result.traces
        _plot_axes(ax, traces.time_s, traces.command_v[0], linewidth=0.8)
        ax.set_title(_display(name) + _nonfinite_note(traces.time_s, traces.command_v[0]))
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
        _time_limits(ax, traces.time_s)
    panels[0].set_ylabel("command u [V]")
    _figure_legend(fig, _axis_handles())
    fig.suptitle("Control effort, trial 0: " + ", ".join(_display(name) for name in results))
    return fig


def _estimates_figure(name: str, time_s: FloatArray, estimates: FloatArray, box: Box | None) -> Figure:
    """Fig. 5/6: one trial's ``estimates`` (K, 3, 3) [time, axis, parameter] vs ``time_s`` (K,) on a 3×3 grid.

    ``box`` is ``(theta_min, theta_max)``, each (3, 3) [axis, parameter]; drawn as a shaded band
    between dashed lines so that staying inside the projection box is visible at a glance.
    """
    fig = _new_figure(12.0, 8.0)
    grid = fig.subplots(3, 3, sharex=True)
    for axis in range(3):
        for param in range(3):
            ax = grid[axis, param]
            ax.plot(time_s, estimates[:, axis, param], color=AXIS_COLOURS[axis], linewidth=1.0)
            if box is not None:
                lo = float(box[0][axis, param])
                hi = float(box[1][axis, param])
                # Light enough that the box reads as background, not as data.
                ax.axhspan(lo, hi, color="tab:gray", alpha=0.08, linewidth=0)
                for bound in (lo, hi):
                    ax.axhline(bound, color="0.35", linestyle="--", linewidth=0.8)
            ax.grid(True, alpha=0.3)
            _time_limits(ax, time_s)
            ax.set_ylabel(f"{AXIS_NAMES[axis]}: {PARAMETER_SYMBOLS[param]} [{PARAMETER_UNITS[param]}]")
            if axis == 0:
                ax.set_title(PARAMETER_SYMBOLS[param])
            if axis == 2:
                ax.set_xlabel("time [s]")
    title = f"{_display(name)}: parameter estimates, trial 0" + _nonfinite_note(time_s, estimates)
    if box is not None:
        title += " (dashed / shaded: projection box)"
    fig.suptitle(title)
    return fig


def _bound_lines(ax: Axes, spec_mm: float, goal_mm: float) -> list[Line2D]:
    """Dashed ±spec and ±goal lines [mm]; returns one handle of each for the legend."""
    handles: list[Line2D] = []
    for level, colour, label in ((spec_mm, "tab:red", "paper spec"), (goal_mm, "tab:purple", "our goal")):
        upper = ax.axhline(level, color=colour, linestyle="--", linewidth=1.1, label=f"{label} ±{level:g} mm")
        ax.axhline(-level, color=colour, linestyle="--", linewidth=1.1)
        handles.append(upper)
    return handles


def _overlay(ax: Axes, time_s: FloatArray, values: FloatArray) -> None:
    """All trials of ``values`` (R, K, 3) [trial, time, axis] as thin lines against ``time_s`` (K,)."""
    # Thin and translucent: with ten trials × three axes the envelope, not a single line, is the point.
    for axis in range(3):
        ax.plot(time_s, values[:, :, axis].T, color=AXIS_COLOURS[axis], linewidth=0.5, alpha=0.6)


def _trials_figure(name: str, result: SimResult) -> Figure:
    """Fig. 10: every recorded trial's tracking (top) and sync (bottom) error [mm] vs time [s].

    The y-range always includes the paper's spec, so the margin to it is what the eye reads.
    """
    traces = result.traces
    n_rec = traces.tracking_error_mm.shape[0]
    fig = _new_figure(9.5, 6.5)
    top, bottom = fig.subplots(2, 1, sharex=True)
    rows: Sequence[tuple[Axes, FloatArray, float, float, str]] = (
        (top, traces.tracking_error_mm, SPEC_TRACKING_MM, GOAL_TRACKING_MM, "tracking error e [mm]"),
        (bottom, traces.sync_error_mm, SPEC_SYNC_MM, GOAL_SYNC_MM, "sync error es [mm]"),
    )
    for ax, values, spec, goal, ylabel in rows:
        _overlay(ax, traces.time_s, values)
        handles = _axis_handles() + _bound_lines(ax, spec, goal)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        _time_limits(ax, traces.time_s)
        # Per panel (the bounds differ between rows) and outside it, so that no line is hidden.
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    bottom.set_xlabel("time [s]")
    trials = "trial" if n_rec == 1 else "trials"
    # Trials are first in the traces; the note wants time first.
    note = _nonfinite_note(
        traces.time_s, np.moveaxis(traces.tracking_error_mm, 1, 0), np.moveaxis(traces.sync_error_mm, 1, 0)
    )
    fig.suptitle(f"{_display(name)}: all {n_rec} recorded {trials} (of {result.n_trials}), all axes{note}")
    return fig
