"""server.console.capture_chart and the Captures view: the chart of a capture the real scope took and
stored, its x axis 0 at the trigger row, its pre-trigger span the one armed, its mark at x = 0.

Captures are made as the server makes them: the real :class:`Scope` fed trace rows (a ramp with a
known crossing) in drain-sized batches, stored in a real :class:`Storage`, read back as the
console reads them (``list_runs`` and ``trace``).  The view runs in a real viser server (no
browser: the real-Chromium check is in tests/e2e/test_console_tools.py).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser

from server.console.capture_chart import EVENT_CHANNELS, MARK_POINTS, CaptureChart, capture_chart
from server.console.programs_view import ProgramsView
from server.machine.trace import COL, N_COLUMNS
from server.service.requests import ScopeArm
from server.service.scope import Scope
from server.service.storage import Storage

DT_S = 1e-3
"""The loop's period in these captures [s] (1 kHz, the reference config's)."""
DRAIN_ROWS = 100
"""Rows per batch handed to the scope: the recorder drains the ring about every 0.1 s."""
CROSSING_TICK = 2345
"""The tick at which tracking_error_mm_0 first reaches 10 µm (see :func:`ramp_rows`)."""
SLOPE_MM_PER_TICK = 1e-5
"""tracking_error_mm_0 rises by 10 nm per tick: 0 at tick CROSSING_TICK − 1000, 10 µm at CROSSING_TICK."""


def ramp_rows(n_rows: int) -> np.ndarray:
    """Trace rows (n_rows, N_COLUMNS), ticks from 0: t_s = tick × DT_S as the machine writes it,
    tracking_error_mm_0 a ramp through 0.01 mm at CROSSING_TICK, axes 1 and 2 its half and third."""
    rows = np.zeros((n_rows, N_COLUMNS))
    ticks = np.arange(n_rows)
    rows[:, COL["tick"]] = ticks
    rows[:, COL["t_s"]] = ticks * DT_S
    # Integer steps scaled once, so that the value at CROSSING_TICK is 0.01 mm and the one before below it.
    error_mm = (ticks - (CROSSING_TICK - 1000)) * SLOPE_MM_PER_TICK
    rows[:, COL["tracking_error_mm_0"]] = error_mm
    rows[:, COL["tracking_error_mm_1"]] = error_mm / 2
    rows[:, COL["tracking_error_mm_2"]] = error_mm / 3
    return rows


@pytest.fixture
def storage(tmp_path: Path) -> Iterator[Storage]:
    with Storage(tmp_path / "captures.db") as s:
        yield s


def take(storage: Storage, arm: ScopeArm, rows: np.ndarray, event: dict[str, Any] | None = None) -> dict[str, Any]:
    """Arm the real scope, feed it ``rows`` a drain at a time (``event`` after the batch holding
    its tick), and return the newest capture as the console lists it."""
    scope = Scope(storage, DT_S)
    scope.arm(arm)
    for start in range(0, len(rows), DRAIN_ROWS):
        batch = rows[start : start + DRAIN_ROWS]
        scope.on_rows(batch)
        if event is not None and batch[0, COL["tick"]] <= event["tick"] <= batch[-1, COL["tick"]]:
            scope.on_event(event)
    captures = storage.list_runs(limit=1, kind="capture")
    assert captures and captures[0]["state"] == "done", captures
    return captures[0]


def chart_of(storage: Storage, capture: dict[str, Any], points: int = 400) -> CaptureChart:
    columns, rows = storage.trace(int(capture["id"]))
    chart = capture_chart(capture, columns, rows, points)
    assert chart is not None
    return chart


def assert_marked_at_zero(chart: CaptureChart) -> None:
    """The mark is at rest everywhere but x = 0, where it strokes from the chart's lowest value
    (channels and rest) to its highest."""
    at_zero = chart.t_ms == 0.0
    assert np.all(chart.trigger_mark[~at_zero] == chart.rest)
    everything = np.concatenate([*chart.values, [chart.rest]])
    assert chart.trigger_mark[at_zero].min() == everything.min() < everything.max()
    assert chart.trigger_mark[at_zero].max() == everything.max()


def test_a_level_capture_is_charted_from_its_trigger_row_with_the_span_armed_and_the_mark_at_zero(
    storage: Storage,
) -> None:
    arm = ScopeArm(channel="tracking_error_mm_0", level=0.01, edge="rising", pre_trigger_s=0.05, post_trigger_s=0.1)
    rows = ramp_rows(3000)
    capture = take(storage, arm, rows)
    chart = chart_of(storage, capture)

    # x = 0 is the trigger row: every sample at 0 has the crossing row's value, in µm; the last
    # sample before it is below the level, as a rising crossing's previous sample is.
    at_zero = chart.t_ms == 0.0
    crossing_um = 1e3 * rows[CROSSING_TICK, COL["tracking_error_mm_0"]]
    assert crossing_um >= 10.0
    assert np.count_nonzero(at_zero) == MARK_POINTS + 1  # the mark's four, and the trigger row
    assert np.all(chart.values[0][at_zero] == crossing_um)
    assert chart.values[0][chart.t_ms < 0][-1] < 10.0
    # The span armed: 50 ms before (50 rows at 1 kHz), 100 ms after, every row charted (no decimation).
    assert chart.t_ms[0] == pytest.approx(-50.0) and chart.t_ms[-1] == pytest.approx(100.0)
    assert len(chart.t_ms) == 50 + 1 + 100 + MARK_POINTS
    assert np.all(np.diff(chart.t_ms) >= 0)
    # The mark: at rest on the level, and a stroke at x = 0 from the lowest value to the highest.
    assert chart.rest == pytest.approx(10.0) and chart.mark_label == "trigger at t = 0 (level 10 µm)"
    assert_marked_at_zero(chart)
    assert chart.labels == ("tracking_error_mm_0",) and chart.y_label == "tracking_error_mm_0 [µm]"
    assert chart.title == (
        f"capture {capture['id']}: tracking_error_mm_0 rising through 10 µm at tick {CROSSING_TICK}, "
        "50 / 100 rows before / after"
    )


def test_a_long_capture_is_decimated_to_the_points_asked_and_keeps_its_trigger_row(storage: Storage) -> None:
    arm = ScopeArm(channel="tracking_error_mm_0", level=0.01, edge="rising", pre_trigger_s=2.0, post_trigger_s=3.0)
    rows = ramp_rows(CROSSING_TICK + 3500)
    capture = take(storage, arm, rows)
    assert capture["n_samples"] == 5001
    chart = chart_of(storage, capture, points=300)

    assert len(chart.t_ms) <= 300 + MARK_POINTS
    assert np.count_nonzero(chart.t_ms == 0.0) == MARK_POINTS + 1
    crossing_um = 1e3 * rows[CROSSING_TICK, COL["tracking_error_mm_0"]]
    assert np.all(chart.values[0][chart.t_ms == 0.0] == crossing_um)
    # The stride is 17 rows (5000 / 299 rounded up), counted from the trigger row: the span is the
    # one armed to within a stride.
    assert -2000.0 <= chart.t_ms[0] < -2000.0 + 17.0
    assert 3000.0 - 17.0 < chart.t_ms[-1] <= 3000.0
    assert_marked_at_zero(chart)


def test_a_move_start_capture_charts_the_three_tracking_errors_with_the_mark_on_zero(storage: Storage) -> None:
    arm = ScopeArm(trigger="move_start", pre_trigger_s=0.02, post_trigger_s=0.03)
    rows = ramp_rows(3000)
    event = {"type": "move", "state": "running", "tick": 1500, "id": 7}
    capture = take(storage, arm, rows, event)
    chart = chart_of(storage, capture)

    assert chart.labels == EVENT_CHANNELS and len(chart.values) == 3
    assert chart.rest == 0.0
    assert chart.t_ms[0] == pytest.approx(-20.0) and chart.t_ms[-1] == pytest.approx(30.0)
    at_zero = chart.t_ms == 0.0
    for axis, values in enumerate(chart.values):
        assert np.all(values[at_zero] == 1e3 * rows[1500, COL[f"tracking_error_mm_{axis}"]])
    assert_marked_at_zero(chart)
    assert chart.title == f"capture {capture['id']}: move_start at tick 1500, 20 / 30 rows before / after"


@pytest.fixture
def gui() -> Iterator[Any]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield server.gui
    finally:
        server.stop()


def test_the_captures_view_charts_the_newest_capture_and_reads_its_rows_only_when_it_changes(
    storage: Storage, gui: Any
) -> None:
    reads: list[int] = []

    def chart_from_store(capture: dict[str, Any]) -> CaptureChart | None:
        reads.append(int(capture["id"]))
        return chart_of(storage, capture)

    view = ProgramsView(gui, 1.0, 2.0, chart_from_store)
    view.refresh([], None, [])
    assert view.capture_chart is None
    arm = ScopeArm(channel="tracking_error_mm_0", level=0.01, pre_trigger_s=0.05, post_trigger_s=0.1)
    first = take(storage, arm, ramp_rows(3000))
    for _ in range(3):  # the publisher's refreshes, once a second
        view.refresh([], None, storage.list_runs(limit=6, kind="capture"))
    assert reads == [first["id"]]
    assert view.capture_chart_id == first["id"]
    assert view.capture_chart.title.startswith(f"capture {first['id']}: tracking_error_mm_0 rising")

    move_start = {"type": "move", "state": "running", "tick": 1500}
    second = take(storage, ScopeArm(trigger="move_start"), ramp_rows(3000), move_start)
    view.refresh([], None, storage.list_runs(limit=6, kind="capture"))
    view.refresh([], None, storage.list_runs(limit=6, kind="capture"))
    assert reads == [first["id"], second["id"]]
    assert view.capture_chart.title.startswith(f"capture {second['id']}: move_start")
    assert len(view.capture_chart.series) == 1 + 1 + 3  # x, the mark, three axes

    for capture in storage.list_runs(kind="capture"):
        storage.delete_run(int(capture["id"]), "test")
    view.refresh([], None, storage.list_runs(limit=6, kind="capture"))
    assert view.capture_chart is None and reads == [first["id"], second["id"]]
