"""The compiled kernel reproduces the numpy implementation it replaced.

``tests/core/fixtures/*.npz`` were recorded by ``scripts/record_kernel_fixtures.py`` on the
numpy code before the kernel existed (issue 13): closed loops of every shipped sim config and
controller, every velocity estimator, and single steps of each function on random inputs.  The
kernel must give the same numbers to 1e-9 mm / mm/s / V; what it does differ by is the last bits
of a few operations (numpy's SIMD exp and BLAS matmul against libm and a plain sum), ~1e-14.
"""

from __future__ import annotations

import dataclasses
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from arcsync_core.controllers import AdaptiveController, AdaptiveState, Measurement, PidState, Reference
from arcsync_core.estimators import ESTIMATORS, EstimatorState, VelocityEstimator
from arcsync_core.plant import PlantState, dac_output, draw_plants, encoder_read, plant_step
from arcsync_core.simulate import SimResult, simulate, simulate_stepped
from server.config.building import build

FIXTURES = Path(__file__).parent / "fixtures"
CONFIGS = FIXTURES / "configs"
"""The configs as the fixtures were recorded (frozen: the shipped ones carry tuned gains since issue 14)."""
TOLERANCE = 1e-9
OBSERVE_S = 1.2  # as recorded
TRACES = {
    "measured_mm": "measured_mm",
    "true_position_mm": "true_position_mm",
    "velocity_mm_s": "velocity_estimate_mm_s",
    "drive_v": "command_v",
}
METRICS = (
    "max_tracking_error_mm",
    "max_sync_error_mm",
    "rms_tracking_error_mm",
    "rms_sync_error_mm",
    "peak_command_v",
    "rms_command_v",
    "saturation_fraction",
)


@cache
def recorded(name: str) -> dict[str, np.ndarray]:
    with np.load(FIXTURES / f"{name}.npz") as data:
        return {k: data[k] for k in data.files}


def assert_matches(result: SimResult, key: str) -> None:
    data = recorded("closed_loop")
    for field, attr in TRACES.items():
        got = getattr(result.traces, attr)
        np.testing.assert_allclose(got, data[f"{key}/{field}"], rtol=0, atol=TOLERANCE, err_msg=f"{key} {field}")
    if f"{key}/estimates" in data:
        assert result.traces.estimates is not None
        np.testing.assert_allclose(result.traces.estimates, data[f"{key}/estimates"], rtol=0, atol=TOLERANCE)
    for name in METRICS:
        got = getattr(result.metrics, name)
        np.testing.assert_allclose(got, data[f"{key}/metrics/{name}"], rtol=0, atol=TOLERANCE, err_msg=f"{key} {name}")


CASES = [
    (config, kind, seed)
    for config in ("reference", "load-change", "drift")
    for kind in ("pid", "ac", "arc")
    for seed in (0, 5)
]


@pytest.mark.parametrize(("config", "kind", "seed"), CASES)
def test_closed_loop_reproduces_the_numpy_recording(config: str, kind: str, seed: int) -> None:
    _, scenario, controllers = build(CONFIGS / f"{config}.yaml")
    scenario = dataclasses.replace(scenario, observe_s=OBSERVE_S)
    assert_matches(simulate(scenario, controllers[kind], 3, seed, record_trials=1), f"{config}/{kind}/{seed}")


@pytest.mark.parametrize("config", ["reference", "drift"])
def test_stepped_loop_reproduces_it_too(config: str) -> None:
    # The sample-at-a-time path (custom measure, unknown controllers) strings the step APIs together.
    _, scenario, controllers = build(CONFIGS / f"{config}.yaml")
    scenario = dataclasses.replace(scenario, observe_s=OBSERVE_S)
    assert_matches(simulate_stepped(scenario, controllers["arc"], 3, 0, record_trials=1), f"{config}/arc/0")


@pytest.mark.parametrize("kind", ESTIMATORS)
@pytest.mark.parametrize("feed", [True, False])
def test_every_estimator_reproduces(kind: str, feed: bool) -> None:
    _, scenario, controllers = build(CONFIGS / "reference.yaml")
    est = VelocityEstimator(kind=kind, use_reference_acceleration=feed)  # type: ignore[arg-type]
    scenario = dataclasses.replace(scenario, observe_s=OBSERVE_S, estimator=est)
    result = simulate(scenario, controllers["arc"], 3, 3)  # recorded with all three trials
    assert_matches(result, f"estimator/{kind}/{int(feed)}")


def test_parallel_and_serial_batches_are_identical() -> None:
    _, scenario, controllers = build(CONFIGS / "drift.yaml")
    scenario = dataclasses.replace(scenario, observe_s=OBSERVE_S)
    one = simulate(scenario, controllers["arc"], 8, 2, record_trials=8, workers=1)
    every = simulate(scenario, controllers["arc"], 8, 2, record_trials=8)
    assert np.array_equal(one.traces.measured_mm, every.traces.measured_mm)
    assert np.array_equal(one.metrics.rms_tracking_error_mm, every.metrics.rms_tracking_error_mm)


def test_progress_chunks_change_nothing() -> None:
    _, scenario, controllers = build(CONFIGS / "reference.yaml")
    seen: list[float] = []
    chunked = simulate(scenario, controllers["arc"], 2, 1, progress=seen.append)
    whole = simulate(scenario, controllers["arc"], 2, 1)
    assert seen[-1] == 1.0 and seen == sorted(seen)
    assert np.array_equal(chunked.traces.command_v, whole.traces.command_v)


def test_step_functions_reproduce() -> None:
    data = recorded("steps")
    rng = np.random.default_rng(20261215)
    n = 200
    _, scenario, controllers = build(CONFIGS / "load-change.yaml")
    plant = dataclasses.replace(
        scenario.plant, position_noise_mm=0.01, disturbance_amplitude_v=0.2, disturbance_frequency_hz=3.0
    )
    truth = draw_plants(plant, n, rng)  # the recorder's first draws
    x, v, drive = data["plant/x"], data["plant/v"], data["plant/drive"]
    for t_s in (0.0, 0.75, 2.0):
        new = plant_step(plant, truth, PlantState(x, v), dac_output(plant, drive), t_s, 1e-3)
        np.testing.assert_allclose(new.position_mm, data[f"plant/{t_s}/x_next"], rtol=0, atol=TOLERANCE)
        np.testing.assert_allclose(new.velocity_mm_s, data[f"plant/{t_s}/v_next"], rtol=0, atol=TOLERANCE)
    assert np.array_equal(dac_output(plant, drive), data["dac/v"])
    assert np.array_equal(encoder_read(plant, x, np.random.default_rng(4)), data["encoder/mm"])
    measured, last, est_v, accel = data["meas/x"], data["meas/last"], data["meas/v"], data["meas/a"]
    for kind in ESTIMATORS:
        for feed in (True, False):
            est = VelocityEstimator(kind=kind, use_reference_acceleration=feed)
            vel, state = est.step(EstimatorState(last, est_v), measured, 1e-3, accel)
            np.testing.assert_allclose(vel, data[f"estimator/{kind}/{int(feed)}/velocity"], rtol=0, atol=TOLERANCE)
            np.testing.assert_allclose(
                state.position_mm, data[f"estimator/{kind}/{int(feed)}/position"], rtol=0, atol=TOLERANCE
            )
    meas = Measurement(measured, est_v)
    ref = Reference(data["ref/x"], data["ref/v"], data["ref/a"])
    for kind, ctrl in controllers.items():
        if isinstance(ctrl, AdaptiveController):
            cmd, st = ctrl.step(AdaptiveState(data[f"{kind}/theta"]), meas, ref, 1e-3)
            np.testing.assert_allclose(st.estimates, data[f"{kind}/estimates"], rtol=0, atol=TOLERANCE)
        else:
            cmd, pst = ctrl.step(PidState(data["pid/integral"]), meas, ref, 1e-3)
            np.testing.assert_allclose(pst.integral_mm_s, data["pid/integral_next"], rtol=0, atol=TOLERANCE)
        np.testing.assert_allclose(cmd, data[f"{kind}/command"], rtol=0, atol=TOLERANCE)
