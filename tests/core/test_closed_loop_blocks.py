"""The batch kernel's blocks of trials (their slow axes' friction sub-steps vectorised across
the block) give, to the bit, what the per-trial step APIs give a sample at a time: the same
functions in the same order per trial, whatever block, lane or thread the trial lands in."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from arcsync_core.kernel.closed_loop import BLOCK, block_size
from arcsync_core.simulate import SimResult, simulate, simulate_stepped
from server.config.building import build
from tests.core.test_kernel_fixtures import CONFIGS

N_TRIALS = BLOCK + 5  # a whole block and a part of one
FIELDS = (
    "measured_mm",
    "true_position_mm",
    "velocity_estimate_mm_s",
    "tracking_error_mm",
    "sync_error_mm",
    "command_v",
)


def assert_identical(got: SimResult, want: SimResult) -> None:
    for field in FIELDS:
        assert np.array_equal(getattr(got.traces, field), getattr(want.traces, field)), field
    if want.traces.estimates is not None:
        assert np.array_equal(got.traces.estimates, want.traces.estimates)
    for field in dataclasses.fields(want.metrics):
        a, b = getattr(got.metrics, field.name), getattr(want.metrics, field.name)
        if isinstance(b, np.ndarray):
            assert np.array_equal(a, b, equal_nan=True), field.name
        else:
            assert a == b, field.name


@pytest.mark.parametrize(("config", "kind"), [("reference", "arc"), ("load-change", "pid"), ("drift", "ac")])
def test_blocks_equal_the_step_apis_to_the_bit(config: str, kind: str) -> None:
    _, scenario, controllers = build(CONFIGS / f"{config}.yaml")
    scenario = dataclasses.replace(scenario, observe_s=0.8)
    batch = simulate(scenario, controllers[kind], N_TRIALS, 4, record_trials=N_TRIALS, workers=1)
    stepped = simulate_stepped(scenario, controllers[kind], N_TRIALS, 4, record_trials=N_TRIALS)
    assert_identical(batch, stepped)
    # Every worker count cuts the trials into other blocks: still the same numbers.
    assert_identical(simulate(scenario, controllers[kind], N_TRIALS, 4, record_trials=N_TRIALS), stepped)


@pytest.mark.parametrize(("n_trials", "threads", "size"), [(1000, 2, BLOCK), (40, 2, 20), (1, 2, 1), (5, 1, 5)])
def test_block_size_gives_every_thread_a_block(n_trials: int, threads: int, size: int) -> None:
    assert block_size(n_trials, threads) == size


def test_slow_axes_are_exercised() -> None:
    # The comparison above means something only if trials stick, break away and reverse: the
    # reference's hold after the move does (velocities exactly 0 between sub-stepped samples).
    _, scenario, controllers = build(CONFIGS / "reference.yaml")
    result = simulate(scenario, controllers["arc"], 4, 4, record_trials=4)
    true_mm = result.traces.true_position_mm
    assert np.any(np.diff(true_mm, axis=1) == 0.0)
