"""server.service.figures: every figure is written as a real PNG, and PID gets no estimate figure.

A tiny closed loop (2 trials, 0.3 s at 1 kHz) keeps this fast; the figures' content is checked
by eye, here only that they exist and are PNGs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from arcsync_core.controllers import AdaptiveController, AnyController, PidController
from arcsync_core.estimators import VelocityEstimator
from arcsync_core.plant import PlantParams
from arcsync_core.simulate import Scenario, SimResult, simulate
from arcsync_core.trajectory import plan_move
from server.service.figures import write_figures

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
THETA1 = 0.0025 * np.array([1.0, 1.25, 0.8])
THETA2 = 0.05 * np.array([1.0, 1.25, 0.8])
THETA_MIN = np.stack([0.4 * THETA1, 0.4 * THETA2, -np.ones(3)], -1)
THETA_MAX = np.stack([2.5 * THETA1, 2.5 * THETA2, np.ones(3)], -1)


def _adaptive(robust: bool) -> AdaptiveController:
    return AdaptiveController(
        np.array([40.0, 35.0, 35.0]),
        np.array([30.0, 25.0, 25.0]),
        np.full(3, 0.3),
        np.broadcast_to(np.array([2e-5, 2e-4, 1.0]), (3, 3)),
        THETA_MIN,
        THETA_MAX,
        np.stack([THETA1, THETA2, np.zeros(3)], -1),
        np.broadcast_to(np.array([1.0, 40.0, 4.0]), (3, 3)),
        robust=robust,
        projection=robust,
        kind="arc" if robust else "ac",
    )


@pytest.fixture(scope="module")
def results() -> dict[str, SimResult]:
    move = plan_move([0, 0, 0], [5, 5, 5], "cycloidal", duration_s=0.2)
    scenario = Scenario(PlantParams(THETA1, THETA2), move, 1e-3, 0.3, VelocityEstimator("observer", bandwidth_hz=60.0))
    controllers: dict[str, AnyController] = {
        "pid": PidController(np.full(3, 30.0), np.full(3, 300.0), np.full(3, 0.3)),
        "ac": _adaptive(False),
        "arc": _adaptive(True),
    }
    return {name: simulate(scenario, c, 2, 1) for name, c in controllers.items()}


def _assert_png(path: Path) -> None:
    assert path.is_file(), path
    data = path.read_bytes()
    assert len(data) > len(PNG_SIGNATURE), path
    assert data.startswith(PNG_SIGNATURE), path


def test_all_figures_written(results: dict[str, SimResult], tmp_path: Path) -> None:
    out = tmp_path / "nested" / "figs"  # missing parents must be created
    boxes = {"ac": (THETA_MIN, THETA_MAX), "arc": (THETA_MIN, THETA_MAX)}
    paths = write_figures(results, out, boxes=boxes)
    names = {p.name for p in paths}
    expected = (
        {"control_effort.png"}
        | {f"{c}_{kind}.png" for c in ("pid", "ac", "arc") for kind in ("errors", "trials")}
        | {"ac_estimates.png", "arc_estimates.png"}
    )
    assert names == expected
    assert len(paths) == len(names)
    for path in paths:
        assert path.parent == out
        _assert_png(path)


def test_pid_only_writes_no_estimates(results: dict[str, SimResult], tmp_path: Path) -> None:
    paths = write_figures({"pid": results["pid"]}, tmp_path)
    for path in paths:
        _assert_png(path)
    assert {p.name for p in paths} == {"pid_errors.png", "pid_trials.png", "control_effort.png"}
    assert not any("estimates" in p.name for p in tmp_path.iterdir())
