"""The core objects a config describes: plant parameters, trajectory, scenario, controllers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import AnyController, ControllerKind
from arcsync_core.errors import ArcsyncError, ConfigError
from arcsync_core.estimators import VelocityEstimator
from arcsync_core.plant import LoadChange, PlantParams
from arcsync_core.registry import CONTROLLER_NAMES, controller_spec
from arcsync_core.registry.spec import ControllerInputs
from arcsync_core.simulate import Scenario
from arcsync_core.trajectory import Move, MoveSequence, back_and_forth, plan_move
from server.config.loading import load_config
from server.config.model import ArcsyncConfig

FloatArray = NDArray[np.float64]


def plant_params(cfg: ArcsyncConfig) -> PlantParams:
    """The core's plant parameters from the config."""
    p = cfg.plant
    load = np.asarray(p.load_scale)
    mm_per_count = 0.0 if p.encoder_counts_per_rev == 0 else 2 * np.pi * p.roller_radius_mm / p.encoder_counts_per_rev
    return PlantParams(
        theta1_nominal_v_s2_mm=p.theta1_nominal_v_s2_mm * load,
        theta2_nominal_v_s_mm=p.theta2_nominal_v_s_mm * load,
        theta_draw_range=(p.theta_draw_range[0], p.theta_draw_range[1]),
        coulomb_range_v=(p.coulomb_range_v[0], p.coulomb_range_v[1]),
        static_ratio=p.static_ratio,
        stribeck_velocity_mm_s=p.stribeck_velocity_mm_s,
        encoder_mm_per_count=mm_per_count,
        command_limit_v=p.command_limit_v,
        dac_bits=p.dac_bits,
        substeps=p.substeps,
        position_noise_mm=p.position_noise_mm,
        disturbance_amplitude_v=p.disturbance.amplitude_v,
        disturbance_frequency_hz=p.disturbance.frequency_hz,
        load_changes=tuple(LoadChange(**c.model_dump()) for c in p.load_changes),
    )


def trajectory(cfg: ArcsyncConfig) -> Move | MoveSequence:
    t = cfg.trajectory
    if t.back_and_forth is not None:
        b = t.back_and_forth
        return back_and_forth(b.distance_mm, b.move_s, b.dwell_s, b.repeats, t.profile)
    return plan_move(
        t.start_mm,
        t.targets_mm,
        t.profile,
        duration_s=t.duration_s,
        max_velocity_mm_s=t.max_velocity_mm_s,
        max_acceleration_mm_s2=t.max_acceleration_mm_s2,
        max_jerk_mm_s3=t.max_jerk_mm_s3,
    )


def scenario(cfg: ArcsyncConfig) -> Scenario:
    """The core's scenario (plant, reference, period, estimator) from the config."""
    e = cfg.velocity_estimator
    return Scenario(
        plant_params(cfg),
        trajectory(cfg),
        cfg.sample_period_s,
        cfg.observe_s,
        VelocityEstimator(e.kind, e.cutoff_hz, e.bandwidth_hz, e.use_reference_acceleration),
    )


def controller(cfg: ArcsyncConfig, kind: ControllerKind) -> AnyController:
    """The controller ``kind`` (a registered name) with the config's gains, built by its registry entry."""
    spec = controller_spec(kind)
    c = cfg.controllers
    est = c.estimates
    boxes = (est.theta1_v_s2_mm, est.theta2_v_s_mm, est.d_v)

    def columns(field: str) -> FloatArray:
        return np.stack([np.asarray(getattr(b, field), dtype=np.float64) for b in boxes], axis=-1)

    section = {name: np.asarray(v, dtype=np.float64) for name, v in c.section(kind).model_dump().items()}
    inputs = ControllerInputs(
        plant=plant_params(cfg),
        command_limit_v=cfg.plant.command_limit_v,
        kp_1_s=np.asarray(c.sync.kp_1_s, dtype=np.float64),
        ks_1_s=np.asarray(c.sync.ks_1_s, dtype=np.float64),
        theta0=columns("initial"),
        theta_min=columns("min"),
        theta_max=columns("max"),
        section=section,
    )
    return spec.build(inputs)


def build(path: Path | str) -> tuple[ArcsyncConfig, Scenario, dict[ControllerKind, AnyController]]:
    """Load a config and build its scenario and every registered controller; ConfigError on any fault."""
    cfg = load_config(path)
    try:
        return cfg, scenario(cfg), {k: controller(cfg, k) for k in CONTROLLER_NAMES}
    except ArcsyncError as exc:
        raise ConfigError(f"{path}: {exc}") from None
