"""Live plots in the console (uPlot through viser's GUI): a rolling window of the telemetry ring.

Four charts share the time axis: tracking error and synchronisation error per axis [µm], the
commands [V], and the nine adaptive estimates as a share of their boxes [%] with the box drawn as
a band from 0 % to 100 %.  The estimates have three different units (V·s²/mm, V·s/mm, V) and
magnitudes; drawn against their own boxes they fit one chart and show at a glance how near each
is to the bound ARC's projection keeps it inside.  The window is decimated to ``points`` samples
(uPlot is cheap, the WebSocket is not), and viser replaces a chart's data whole.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from server.machine.trace import COL, axis_columns

FloatArray = NDArray[np.float64]

AXIS_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c")
PARAMETERS = ("θ1", "θ2", "d")
PARAMETER_DASH = ((), (6, 3), (2, 3))
"""Line dash per parameter in the estimates chart: colour is the axis, dash the parameter."""


def _columns(name: str) -> range:
    cols = axis_columns(name)
    return range(cols.start, cols.stop)


PLOT_COLUMNS = [
    COL["t_s"],
    *_columns("tracking_error_mm"),
    *_columns("sync_error_mm"),
    *_columns("command_v"),
    *range(COL["estimate_0_theta1"], COL["estimate_0_theta1"] + 9),
]
"""Ring columns the plots read: t, tracking (3), sync (3), command (3), estimates (9)."""


def decimate(rows: FloatArray, points: int) -> FloatArray:
    """Every k-th row so that at most ``points`` remain, always keeping the newest row."""
    if len(rows) <= points:
        return rows
    step = int(np.ceil(len(rows) / points))
    return rows[np.arange(len(rows) - 1, -1, -step)[::-1]]


def box_share_percent(estimates: FloatArray, theta_min: FloatArray, theta_max: FloatArray) -> FloatArray:
    """Estimates (k, 9) as % of their boxes (3, 3 flattened to 9): 0 at the lower bound, 100 at the upper."""
    lo = np.asarray(theta_min, dtype=np.float64).reshape(9)
    hi = np.asarray(theta_max, dtype=np.float64).reshape(9)
    width = np.where(hi > lo, hi - lo, 1.0)
    return 100.0 * (estimates - lo) / width


class LivePlots:
    """The four charts in a viser GUI container; :meth:`update` redraws them from ring rows."""

    def __init__(self, gui: Any, window_s: float, points: int) -> None:
        self.window_s = window_s
        self.points = points
        empty = np.zeros(2)
        t_axis = {"label": "t [s]"}

        def three() -> tuple[Any, ...]:
            return (
                {"label": "t [s]"},
                *({"label": f"axis {a}", "stroke": AXIS_COLOURS[a], "width": 1.5} for a in range(3)),
            )

        def chart(title: str, y_label: str) -> Any:
            return gui.add_uplot(
                data=(empty, empty, empty, empty),
                series=three(),
                title=title,
                axes=(t_axis, {"label": y_label}),
                aspect=2.0,
                scales={"x": {"time": False}},
            )

        self.tracking = chart("tracking error e = x_d − x", "e [µm]")
        self.sync = chart("synchronisation error e_s = e − ē", "e_s [µm]")
        self.command = chart("command", "u [V]")
        estimate_series: list[dict[str, Any]] = [{"label": "t [s]"}]
        for axis in range(3):
            for j, name in enumerate(PARAMETERS):
                estimate_series.append(
                    {
                        "label": f"{name} axis {axis}",
                        "stroke": AXIS_COLOURS[axis],
                        "width": 1.2,
                        "dash": list(PARAMETER_DASH[j]),
                    }
                )
        estimate_series += [
            {"label": "box min", "stroke": "#bbbbbb", "width": 1},
            {"label": "box max", "stroke": "#bbbbbb", "width": 1},
        ]
        self.estimates = gui.add_uplot(
            data=tuple(empty for _ in range(12)),
            series=tuple(estimate_series),
            title="estimates as % of their box (ARC keeps them inside)",
            axes=(t_axis, {"label": "share of box [%]"}),
            aspect=2.0,
            bands=({"series": (11, 10), "fill": "rgba(120, 160, 255, 0.12)"},),
            scales={"x": {"time": False}, "y": {"auto": False, "range": [-10, 110]}},
        )

    def update(
        self, rows: FloatArray, theta_min: FloatArray | None, theta_max: FloatArray | None, estimates: bool = True
    ) -> None:
        """Redraw from ring rows of PLOT_COLUMNS (oldest first); call inside ``server.atomic()``.

        ``estimates``: redraw the estimates chart too.  The estimates adapt over seconds, so the
        console redraws their chart at half the rate of the others: each chart redrawn costs the
        browser a canvas drawn and composited, in software without a GPU.
        """
        if len(rows) < 2:
            return
        rows = decimate(rows, self.points)
        t = rows[:, 0]
        self.tracking.data = (t, *(1e3 * rows[:, 1 + a] for a in range(3)))
        self.sync.data = (t, *(1e3 * rows[:, 4 + a] for a in range(3)))
        self.command.data = (t, *(rows[:, 7 + a] for a in range(3)))
        if not estimates:
            return
        estimates_rows = rows[:, 10:19]
        if theta_min is None or theta_max is None or not np.all(np.isfinite(estimates_rows)):
            return  # PID has no estimates (and uPlot's autoscale does not take NaN): keep the last chart
        share = box_share_percent(estimates_rows, theta_min, theta_max)
        self.estimates.data = (t, *(share[:, k] for k in range(9)), np.zeros_like(t), np.full_like(t, 100.0))
