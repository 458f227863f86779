"""The scenario's sections: the plant, the trajectory, the velocity estimator."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from server.config.fields import Finite, NonNegative, PerAxis, Positive, PositivePerAxis, Range, Strict


class DisturbanceConfig(Strict):
    amplitude_v: NonNegative = 0.0
    frequency_hz: NonNegative = 0.0


class LoadChangeConfig(Strict):
    axis: Annotated[int, Field(ge=0, le=2)]
    time_s: NonNegative
    theta1_scale: Positive = 1.0
    theta2_scale: Positive = 1.0
    ramp_s: NonNegative = 0.0


class PlantConfig(Strict):
    theta1_nominal_v_s2_mm: Positive
    theta2_nominal_v_s_mm: Positive
    load_scale: PositivePerAxis = [1.0, 1.0, 1.0]
    theta_draw_range: Range = [0.7, 1.4]
    coulomb_range_v: Range = [0.1, 0.4]
    static_ratio: Annotated[float, Field(ge=1, allow_inf_nan=False)] = 1.4
    stribeck_velocity_mm_s: Positive = 2.0
    encoder_counts_per_rev: Annotated[int, Field(ge=0)] = 4096
    roller_radius_mm: Positive = 10.0
    command_limit_v: Positive = 10.0
    dac_bits: Annotated[int, Field(ge=0, le=32)] = 12
    substeps: Annotated[int, Field(ge=1, le=1000)] = 10
    position_noise_mm: NonNegative = 0.0
    disturbance: DisturbanceConfig = DisturbanceConfig()
    load_changes: list[LoadChangeConfig] = []

    @model_validator(mode="after")
    def _ranges(self) -> PlantConfig:
        lo, hi = self.theta_draw_range
        if not 0 < lo <= hi:
            raise ValueError(f"theta_draw_range: {self.theta_draw_range} must satisfy 0 < low <= high")
        clo, chi = self.coulomb_range_v
        if not 0 <= clo <= chi:
            raise ValueError(f"coulomb_range_v: {self.coulomb_range_v} must satisfy 0 <= low <= high")
        return self


class BackAndForthConfig(Strict):
    distance_mm: Finite
    move_s: Positive
    dwell_s: NonNegative
    repeats: Annotated[int, Field(ge=1, le=100_000)]


class TrajectoryConfig(Strict):
    profile: Literal["cycloidal", "trapezoidal", "scurve"] = "cycloidal"
    start_mm: PerAxis = [0.0, 0.0, 0.0]
    targets_mm: PerAxis | None = None
    duration_s: Positive | None = None
    max_velocity_mm_s: PositivePerAxis | None = None
    max_acceleration_mm_s2: PositivePerAxis | None = None
    max_jerk_mm_s3: PositivePerAxis | None = None
    back_and_forth: BackAndForthConfig | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> TrajectoryConfig:
        if (self.targets_mm is None) == (self.back_and_forth is None):
            raise ValueError("give exactly one of targets_mm (one move) or back_and_forth (a sequence)")
        return self


class EstimatorConfig(Strict):
    kind: Literal["backward", "filtered", "observer"] = "observer"
    cutoff_hz: Positive = 150.0
    bandwidth_hz: Positive = 60.0
    use_reference_acceleration: bool = True
