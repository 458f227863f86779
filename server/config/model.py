"""The whole file's model, with the checks that span sections."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from server.config.controllers import ControllersConfig
from server.config.fields import Positive, Strict
from server.config.hal import HalConfig, SimConfig
from server.config.operation import LoopConfig, SafetyConfig, ServerConfig, StorageConfig
from server.config.scenario import EstimatorConfig, PlantConfig, TrajectoryConfig


class ArcsyncConfig(Strict):
    """The whole file."""

    sample_period_s: Annotated[float, Field(gt=0, le=1.0, allow_inf_nan=False)] = 1e-3
    observe_s: Positive
    seed: Annotated[int, Field(ge=0)] = 0
    plant: PlantConfig
    trajectory: TrajectoryConfig
    velocity_estimator: EstimatorConfig = EstimatorConfig()
    controllers: ControllersConfig
    hal: HalConfig = HalConfig()
    sim: SimConfig = SimConfig()
    loop: LoopConfig = LoopConfig()
    safety: SafetyConfig = SafetyConfig()
    server: ServerConfig = ServerConfig()
    storage: StorageConfig = StorageConfig()

    @model_validator(mode="after")
    def _estop_below_loop(self) -> ArcsyncConfig:
        e, loop = self.server.estop.realtime_priority, self.loop.realtime_priority
        if e > 0 and loop > 0 and e >= loop:
            raise ValueError(
                f"server.estop.realtime_priority: {e} must be below loop.realtime_priority {loop} "
                "(the listener must never preempt the loop)"
            )
        return self

    @model_validator(mode="after")
    def _torque_range(self) -> ArcsyncConfig:
        c = self.hal.canopen
        if c is not None:
            peak = self.plant.command_limit_v * c.units.torque_per_mille_per_v
            if peak > 32767:
                raise ValueError(
                    f"hal.canopen.units.torque_per_mille_per_v: {c.units.torque_per_mille_per_v} makes "
                    f"the command limit {self.plant.command_limit_v} V {peak:.0f} ‰, beyond 0x6071's "
                    "INT16 range (32767)"
                )
        return self
