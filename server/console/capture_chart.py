"""The chart of the newest scope capture: its channel against time relative to the trigger, with the
trigger marked.

Pure functions of what the store records for a capture (:mod:`server.service.scope`): the run's
``params.settings`` (the arm: trigger, channel, level, edge), its ``metrics`` (``trigger_tick``,
``trigger_t_s``, ``pre_trigger_rows``, ``post_trigger_rows``) and its trace rows.  The console
reads the rows once per new capture and hands them here; nothing here needs a browser.

The trigger mark is one series, a crosshair through the trigger: a vertical stroke at x = 0
spanning the chart's y range, and at rest on the level (level triggers) or on zero (event
triggers, whose channels are tracking errors).  uPlot's aligned data has one x array for every
series and viser sends Float64Arrays (no nulls, so no gaps), hence a series that is a vertical
line alone cannot be drawn: the stroke is made of four extra samples all at x = 0 (rest, bottom,
top, rest), and the rest of the series is the horizontal line every trigger has a use for.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from arcsync_core.gain_ranges import PARAMETER_NAMES, PARAMETER_UNITS

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

CAPTURE_POINTS = 400
"""Rows charted at most (a default capture, 0.25 s at 1 kHz, is charted whole; a 12 s one is
decimated): uPlot is cheap, the WebSocket message to every console is not."""
EVENT_CHANNELS = ("tracking_error_mm_0", "tracking_error_mm_1", "tracking_error_mm_2")
"""Charted for move_start, trip and e-stop captures, which name no channel: a trip is most often a
following-error limit, and a move's start or an e-stop shows first in how far each axis lags."""
EVENT_Y_LABEL = "e [µm]"
"""The y axis of an event capture's chart (the live tracking-error chart's label)."""
MARK_POINTS = 4
"""Samples the trigger mark adds at x = 0 (rest, bottom, top, rest)."""

ESTIMATE_UNITS = dict(zip(PARAMETER_NAMES, PARAMETER_UNITS, strict=True))
"""The adaptive estimates' units by parameter name (the trace's ``estimate_<axis>_<name>``)."""


@dataclass(frozen=True)
class CaptureChart:
    """What the console's capture chart draws, in display units.

    ``t_ms`` (n,): time relative to the trigger [ms], ascending, 0 at the trigger row;
    ``values``: one (n,) array per entry of ``labels``, in ``unit``; ``trigger_mark`` (n,): the
    crosshair through the trigger (see the module docstring), in ``unit``, named ``mark_label``;
    ``rest``: its horizontal line's value (the level, or 0) in ``unit``.
    """

    capture_id: int
    title: str
    y_label: str
    unit: str
    labels: tuple[str, ...]
    t_ms: FloatArray
    values: tuple[FloatArray, ...]
    trigger_mark: FloatArray
    mark_label: str
    rest: float


def column_unit(column: str) -> tuple[str, float]:
    """The display unit of a trace column and the factor from its stored unit to it.

    Tracking and synchronisation errors are shown in µm, as the live plots show them (they are
    micrometres in size); every other column in the unit its name carries.
    """
    if column.startswith(("tracking_error_mm_", "sync_error_mm_")):
        return "µm", 1e3
    if column.startswith("velocity_mm_s_"):
        return "mm/s", 1.0
    if column.startswith(("desired_mm_", "measured_mm_")):
        return "mm", 1.0
    if column.startswith("command_v_"):
        return "V", 1.0
    if column.startswith("estimate_"):
        return ESTIMATE_UNITS[column.rsplit("_", 1)[1]], 1.0
    if column == "t_s":
        return "s", 1.0
    return "", 1.0  # tick, state, move_id: counts and codes


def capture_channels(settings: dict[str, Any]) -> tuple[str, ...]:
    """The columns to chart for an arm (``params.settings``): a level trigger's channel, or
    :data:`EVENT_CHANNELS` for an event trigger."""
    if settings.get("trigger") == "level" and settings.get("channel"):
        return (str(settings["channel"]),)
    return EVENT_CHANNELS


def trigger_text(settings: dict[str, Any], trigger_tick: int) -> str:
    """Why the capture triggered, e.g. ``tracking_error_mm_0 rising through 10 µm at tick 1200``
    (the level in the chart's unit), or ``move_start at tick 1200``."""
    if settings.get("trigger") == "level":
        channel = str(settings["channel"])
        unit, factor = column_unit(channel)
        level = f"{factor * float(settings['level']):g} {unit}".rstrip()
        return f"{channel} {settings.get('edge', 'rising')} through {level} at tick {trigger_tick}"
    return f"{settings.get('trigger')} at tick {trigger_tick}"


def trigger_index(ticks: FloatArray, trigger_tick: int) -> int:
    """Index of the trigger row in ``ticks`` (n,), ascending; where it would be if the ring
    overran and lost it (the capture is then marked incomplete)."""
    return int(np.searchsorted(ticks, trigger_tick))


def decimate_around(n_rows: int, keep: int, points: int) -> IntArray:
    """Every k-th of ``n_rows`` row indices, the stride k the smallest that leaves at most
    ``points``, counted from ``keep`` so that the trigger row is always among them."""
    if n_rows <= points:
        return np.arange(n_rows)
    step = int(np.ceil((n_rows - 1) / max(points - 1, 1)))
    return np.arange(min(keep, n_rows - 1) % step, n_rows, step)


def with_trigger_mark(
    t_ms: FloatArray, values: tuple[FloatArray, ...], rest: float
) -> tuple[FloatArray, tuple[FloatArray, ...], FloatArray]:
    """``t_ms`` (n,) and ``values`` (n,) each with :data:`MARK_POINTS` samples inserted at x = 0,
    and the mark (n + 4,): ``rest`` everywhere but the inserted bottom and top, which span every
    value and ``rest``.  The channels take their value at x = 0 on the inserted samples (the
    trigger row's own, when it is there), so their lines are unchanged."""
    at = int(np.searchsorted(t_ms, 0.0))
    zeros = np.zeros(MARK_POINTS)
    bottom = min(rest, *(float(np.min(v)) for v in values))
    top = max(rest, *(float(np.max(v)) for v in values))
    if top == bottom:  # a flat capture: give the stroke a height uPlot can scale
        bottom, top = bottom - 1.0, top + 1.0
    t_out = np.insert(t_ms, at, zeros)
    values_out = tuple(np.insert(v, at, np.full(MARK_POINTS, np.interp(0.0, t_ms, v))) for v in values)
    mark = np.full(len(t_out), rest)
    mark[at + 1], mark[at + 2] = bottom, top
    return t_out, values_out, mark


def capture_chart(
    capture: dict[str, Any], columns: list[str], rows: FloatArray, points: int = CAPTURE_POINTS
) -> CaptureChart | None:
    """The chart of one capture: ``capture`` as ``GET /api/captures/{id}`` gives it (finished:
    with ``metrics``), ``columns`` and ``rows`` (n, len(columns)) its trace as
    :meth:`Storage.trace` reads it.  At most ``points`` rows are charted (plus the mark's four).
    None when there is nothing to draw (fewer than two rows with finite values, e.g. the
    estimates of a PID run, which are NaN)."""
    metrics = capture.get("metrics") or {}
    settings = (capture.get("params") or {}).get("settings") or {}
    channels = capture_channels(settings)
    unit, factor = column_unit(channels[0])
    col = {name: i for i, name in enumerate(columns)}
    data = factor * rows[:, [col[c] for c in channels]]
    finite = np.all(np.isfinite(data), axis=1)
    rows, data = rows[finite], data[finite]
    if len(rows) < 2:
        return None
    trigger_tick = int(metrics["trigger_tick"])
    # The rows' t_s is tick × period, as the scope's trigger_t_s is: the trigger row is at exactly 0.
    t_ms = 1e3 * (rows[:, col["t_s"]] - float(metrics["trigger_t_s"]))
    kept = decimate_around(len(rows), trigger_index(rows[:, col["tick"]], trigger_tick), points)
    level = settings.get("level") if settings.get("trigger") == "level" else None
    rest = 0.0 if level is None else factor * float(level)
    mark_label = (
        f"trigger at t = 0 ({settings.get('trigger')}; e = 0)"
        if level is None
        else f"trigger at t = 0 (level {f'{rest:g} {unit}'.rstrip()})"
    )
    t_out, values, mark = with_trigger_mark(t_ms[kept], tuple(data[kept, j] for j in range(len(channels))), rest)
    rows_text = f"{metrics.get('pre_trigger_rows', '?')} / {metrics.get('post_trigger_rows', '?')} rows before / after"
    return CaptureChart(
        capture_id=int(capture["id"]),
        title=f"capture {capture['id']}: {trigger_text(settings, trigger_tick)}, {rows_text}",
        y_label=EVENT_Y_LABEL if len(channels) > 1 else f"{channels[0]} [{unit}]" if unit else channels[0],
        unit=unit,
        labels=channels,
        t_ms=t_out,
        values=values,
        trigger_mark=mark,
        mark_label=mark_label,
        rest=rest,
    )
