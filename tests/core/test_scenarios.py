"""The reference, drift and load-change scenarios meet their numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from arcsync_core.simulate import simulate
from server.config.building import build

PAPER_TRACKING_MM = 0.4
PAPER_SYNC_MM = 0.2


@pytest.mark.parametrize("kind", ["ac", "arc"])
def test_reference_meets_the_papers_spec_on_10_trials(kind: str, configs_dir: Path) -> None:
    cfg, scenario, ctrls = build(configs_dir / "reference.yaml")
    s = simulate(scenario, ctrls[kind], 10, cfg.seed).metrics.summary()
    assert s["max_tracking_error_mm"] < PAPER_TRACKING_MM
    assert s["max_sync_error_mm"] < PAPER_SYNC_MM
    if kind == "arc":
        assert s["estimates_in_bounds"] is True
        # Our own goal, on these 10 trials: 4 counts tracking, 2 counts synchronisation.
        assert s["max_tracking_error_mm"] <= 0.06
        assert s["max_sync_error_mm"] <= 2 * scenario.plant.encoder_mm_per_count


def test_backward_difference_arc_still_meets_the_papers_spec(configs_dir: Path) -> None:
    """The paper's own velocity estimate: worse, but within its published figures."""
    import dataclasses

    from arcsync_core.estimators import VelocityEstimator

    cfg, scenario, ctrls = build(configs_dir / "reference.yaml")
    paper = dataclasses.replace(scenario, estimator=VelocityEstimator("backward"))
    s = simulate(paper, ctrls["arc"], 10, cfg.seed).metrics.summary()
    assert s["max_tracking_error_mm"] < PAPER_TRACKING_MM
    assert s["max_sync_error_mm"] < PAPER_SYNC_MM


def test_drift_ac_leaves_its_box_arc_stays_inside(configs_dir: Path) -> None:
    cfg, scenario, ctrls = build(configs_dir / "drift.yaml")
    assert scenario.trajectory.end_s >= 60.0
    ac = simulate(scenario, ctrls["ac"], 2, cfg.seed, record_trials=0).metrics
    arc = simulate(scenario, ctrls["arc"], 2, cfg.seed, record_trials=0).metrics
    assert ac.estimates_in_bounds is not None and arc.estimates_in_bounds is not None
    assert not np.any(ac.estimates_in_bounds), "AC's estimates should drift out of their boxes"
    assert np.all(arc.estimates_in_bounds), "ARC's projection should keep every estimate inside"
    assert arc.finite and ac.finite


def test_load_change_arc_meets_the_papers_spec(configs_dir: Path) -> None:
    cfg, scenario, ctrls = build(configs_dir / "load-change.yaml")
    assert scenario.plant.load_changes[0].theta1_scale == 1.5
    result = simulate(scenario, ctrls["arc"], 10, cfg.seed)
    s = result.metrics.summary()
    assert s["max_tracking_error_mm"] < PAPER_TRACKING_MM
    assert s["max_sync_error_mm"] < PAPER_SYNC_MM
    # The change really happened: the same draws without it give other commands.
    _, ref_scenario, _ = build(configs_dir / "reference.yaml")
    plain = simulate(ref_scenario, ctrls["arc"], 10, cfg.seed)
    late = result.traces.time_s > 0.5
    assert not np.allclose(result.traces.command_v[:, late], plain.traces.command_v[:, late])
