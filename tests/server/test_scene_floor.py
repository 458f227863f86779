"""The console's floor grid, drawn as line segments (server/console/scene.py: floor_lines)."""

from __future__ import annotations

import numpy as np

from server.console.scene import FLOOR_CELL_RGB, FLOOR_SECTION_RGB, floor_lines


def test_the_floor_has_a_line_every_cell_across_its_whole_extent_and_darker_sections() -> None:
    points, colours = floor_lines((-45.0, 145.0), (-100.0, 100.0), cell_mm=10.0, section_mm=50.0)
    assert points.shape == colours.shape == (19 + 21, 2, 3)
    assert np.all(points[:, :, 2] == 0.0)
    across_x = points[:, 0, 0] == points[:, 1, 0]  # lines of constant x, spanning y
    xs = np.sort(points[across_x, 0, 0])
    np.testing.assert_array_equal(xs, np.arange(-40.0, 141.0, 10.0))
    assert np.all(points[across_x, 0, 1] == -100.0) and np.all(points[across_x, 1, 1] == 100.0)
    ys = np.sort(points[~across_x, 0, 1])
    np.testing.assert_array_equal(ys, np.arange(-100.0, 101.0, 10.0))
    assert np.all(points[~across_x, 0, 0] == -45.0) and np.all(points[~across_x, 1, 0] == 145.0)
    at = np.where(across_x, points[:, 0, 0], points[:, 0, 1])
    section = np.isclose(np.mod(at, 50.0), 0.0)
    assert np.all(colours[section] == FLOOR_SECTION_RGB)
    assert np.all(colours[~section] == FLOOR_CELL_RGB)
    assert section.sum() == 3 + 5  # x = 0, 50, 100; y = -100, -50, 0, 50, 100
