"""Record the numerics' outputs as test fixtures: ``python scripts/record_kernel_fixtures.py``.

Run once, on the numpy implementation, before the compiled kernel replaced it (issue 13): the
kernel must reproduce these files to 1e-9 mm / 1e-9 V (``tests/core/test_kernel_fixtures.py``).
Running it again records whatever the code computes now, so only do that on purpose, after an
intended change of the numerics, and say so in the commit.

Two kinds of file, under ``tests/core/fixtures/``:

* ``closed_loop.npz``: for every shipped sim config, controller and a few seeds, a short
  ``simulate`` of 3 trials (the first 1.2 s of the config's move, so that the drift config's 60 s
  run stays small): measured and true positions, velocity estimates and DAC output of trial 0
  (1, K, 3) each, the estimates (K, 3, 3) for the adaptive controllers, and the per-trial
  metrics (3, 3).  Plus the reference config under each velocity estimator.
* ``steps.npz``: single calls of every step function on random inputs (200 trials × 3 axes,
  seed 20261215): plant, DAC, encoder, the estimators and the controllers, including axes at
  rest, below breakaway and crossing zero velocity.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from arcsync_core.controllers import AdaptiveController, AdaptiveState, Measurement, PidState, Reference  # noqa: E402
from arcsync_core.estimators import ESTIMATORS, EstimatorState, VelocityEstimator  # noqa: E402
from arcsync_core.plant import PlantState, dac_output, draw_plants, encoder_read, plant_step  # noqa: E402
from arcsync_core.simulate import simulate  # noqa: E402
from server.config.building import build  # noqa: E402

FIXTURES = ROOT / "tests" / "core" / "fixtures"
CONFIGS = ("reference", "load-change", "drift")
FROZEN_CONFIGS = FIXTURES / "configs"
"""The configs the fixtures were recorded from, frozen before issue 14 tuned the shipped gains."""
SEEDS = (0, 5)
N_TRIALS = 3
RECORDED = 1
OBSERVE_S = 1.2


def closed_loop() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}

    def record(key: str, result) -> None:  # type: ignore[no-untyped-def]
        tr = result.traces
        out[f"{key}/measured_mm"] = tr.measured_mm
        out[f"{key}/true_position_mm"] = tr.true_position_mm
        out[f"{key}/velocity_mm_s"] = tr.velocity_estimate_mm_s
        out[f"{key}/drive_v"] = tr.command_v
        if tr.estimates is not None:
            out[f"{key}/estimates"] = tr.estimates
        m = result.metrics
        for name in ("max_tracking_error_mm", "max_sync_error_mm", "rms_tracking_error_mm", "rms_sync_error_mm"):
            out[f"{key}/metrics/{name}"] = getattr(m, name)
        for name in ("peak_command_v", "rms_command_v", "saturation_fraction"):
            out[f"{key}/metrics/{name}"] = getattr(m, name)

    for name in CONFIGS:
        _, scenario, controllers = build(FROZEN_CONFIGS / f"{name}.yaml")
        scenario = dataclasses.replace(scenario, observe_s=OBSERVE_S)
        for kind, ctrl in controllers.items():
            for seed in SEEDS:
                result = simulate(scenario, ctrl, N_TRIALS, seed, record_trials=RECORDED)
                record(f"{name}/{kind}/{seed}", result)
    _, scenario, controllers = build(FROZEN_CONFIGS / "reference.yaml")
    scenario = dataclasses.replace(scenario, observe_s=OBSERVE_S)
    for kind in ESTIMATORS:
        for feed in (True, False):
            est = VelocityEstimator(kind=kind, use_reference_acceleration=feed)
            result = simulate(dataclasses.replace(scenario, estimator=est), controllers["arc"], N_TRIALS, 3)
            record(f"estimator/{kind}/{int(feed)}", result)
    return out


def steps() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(20261215)
    n = 200
    out: dict[str, np.ndarray] = {}
    _, scenario, controllers = build(FROZEN_CONFIGS / "load-change.yaml")
    plant = dataclasses.replace(scenario.plant, position_noise_mm=0.01, disturbance_amplitude_v=0.2)
    plant = dataclasses.replace(plant, disturbance_frequency_hz=3.0)
    truth = draw_plants(plant, n, rng)
    x = rng.uniform(-50, 50, (n, 3))
    v = rng.choice([0.0, 1.0], (n, 3)) * rng.uniform(-40, 40, (n, 3))
    v[:20] = rng.uniform(-0.5, 0.5, (20, 3))  # slow: Stribeck, reversals, sticking
    drive = rng.uniform(-1.0, 1.0, (n, 3)) * rng.choice([0.2, 3.0, 12.0], (n, 3))
    out["plant/x"], out["plant/v"], out["plant/drive"] = x, v, drive
    for t_s in (0.0, 0.75, 2.0):
        new = plant_step(plant, truth, PlantState(x, v), dac_output(plant, drive), t_s, 1e-3)
        out[f"plant/{t_s}/x_next"], out[f"plant/{t_s}/v_next"] = new.position_mm, new.velocity_mm_s
    out["dac/v"] = dac_output(plant, drive)
    out["encoder/mm"] = encoder_read(plant, x, np.random.default_rng(4))
    measured = x + rng.normal(0, 0.02, (n, 3))
    est_v = rng.uniform(-30, 30, (n, 3))
    accel = rng.uniform(-500, 500, (n, 3))
    out["meas/x"], out["meas/last"], out["meas/v"], out["meas/a"] = measured, x, est_v, accel
    for kind in ESTIMATORS:
        for feed in (True, False):
            est = VelocityEstimator(kind=kind, use_reference_acceleration=feed)
            vel, st = est.step(EstimatorState(x, est_v), measured, 1e-3, accel)
            out[f"estimator/{kind}/{int(feed)}/velocity"] = vel
            out[f"estimator/{kind}/{int(feed)}/position"] = st.position_mm
    xd = x + rng.normal(0, 0.5, (n, 3))
    vd = est_v + rng.normal(0, 5, (n, 3))
    ad = rng.uniform(-800, 800, (n, 3))
    out["ref/x"], out["ref/v"], out["ref/a"] = xd, vd, ad
    meas = Measurement(measured, est_v)
    ref = Reference(xd, vd, ad)
    integral = rng.normal(0, 0.05, (n, 3))
    out["pid/integral"] = integral
    for kind, ctrl in controllers.items():
        if isinstance(ctrl, AdaptiveController):
            theta = ctrl.theta_min + rng.uniform(0, 1, (n, 3, 3)) * (ctrl.theta_max - ctrl.theta_min)
            out[f"{kind}/theta"] = theta
            cmd, st = ctrl.step(AdaptiveState(theta), meas, ref, 1e-3)
            out[f"{kind}/command"], out[f"{kind}/estimates"] = cmd, st.estimates
        else:
            cmd, pst = ctrl.step(PidState(integral), meas, ref, 1e-3)
            out[f"{kind}/command"], out[f"{kind}/integral_next"] = cmd, pst.integral_mm_s
    return out


def main() -> None:
    FIXTURES.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(FIXTURES / "closed_loop.npz", **closed_loop())
    np.savez_compressed(FIXTURES / "steps.npz", **steps())
    for f in sorted(FIXTURES.glob("*.npz")):
        print(f"{f.relative_to(ROOT)}: {f.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
