"""The YAML configuration: validated with pydantic at the edge, then turned into core objects.

Every per-axis value is a list of exactly three numbers; NaN and infinity are refused; unknown
keys are refused (a typo is an error, not a silent default).  Any failure raises
:class:`arcsync_core.ConfigError` naming the YAML path, the value and the bound, e.g.
``configs/x.yaml: controllers.arc.k_v_s_mm[1]: -0.3: Input should be greater than 0``.

A leaf: it imports only ``arcsync_core`` (the controllers' sections come from its registry).
Modules: ``fields`` (per-axis types, the strict base), ``scenario`` (plant, trajectory,
estimator), ``controllers`` (sync, estimates, one generated section per registered
controller), ``hal`` (hal, sim, the CANopen drives), ``operation`` (loop, safety, server,
storage), ``model`` (the whole file), ``loading`` (read, validate, describe errors),
``building`` (plant parameters, scenario, controllers).

``building`` is not imported here: it needs the core's numerics (numpy, the compiled kernel,
~0.6 s of imports), and loading a config does not (``serve`` loads one before it starts the loop
process).  Who builds imports it: ``from server.config.building import build``.
"""

from server.config.controllers import (
    SECTION_MODELS,
    ControllersConfig,
    EstimateBox,
    EstimatesConfig,
    SyncConfig,
)
from server.config.fields import (
    Finite,
    NonNegative,
    NonNegativePerAxis,
    PerAxis,
    Positive,
    PositivePerAxis,
    Range,
    Strict,
)
from server.config.hal import (
    CAN_BITRATES_BIT_S,
    CanopenConfig,
    CanopenEmulatorConfig,
    CanopenEstopInputConfig,
    CanopenUnitsConfig,
    FaultConfig,
    HalConfig,
    MasterSilenceConfig,
    SimConfig,
)
from server.config.loading import load_config, parse_config
from server.config.model import ArcsyncConfig
from server.config.operation import (
    ConsoleConfig,
    EstopPortConfig,
    LimitsConfig,
    LoopConfig,
    SafetyConfig,
    ServerConfig,
    StorageConfig,
)
from server.config.scenario import (
    BackAndForthConfig,
    DisturbanceConfig,
    EstimatorConfig,
    LoadChangeConfig,
    PlantConfig,
    TrajectoryConfig,
)

__all__ = [
    "CAN_BITRATES_BIT_S",
    "SECTION_MODELS",
    "ArcsyncConfig",
    "BackAndForthConfig",
    "CanopenConfig",
    "CanopenEmulatorConfig",
    "CanopenEstopInputConfig",
    "CanopenUnitsConfig",
    "ConsoleConfig",
    "ControllersConfig",
    "DisturbanceConfig",
    "EstimateBox",
    "EstimatesConfig",
    "EstimatorConfig",
    "EstopPortConfig",
    "FaultConfig",
    "Finite",
    "HalConfig",
    "LimitsConfig",
    "LoadChangeConfig",
    "LoopConfig",
    "MasterSilenceConfig",
    "NonNegative",
    "NonNegativePerAxis",
    "PerAxis",
    "PlantConfig",
    "Positive",
    "PositivePerAxis",
    "Range",
    "SafetyConfig",
    "ServerConfig",
    "SimConfig",
    "StorageConfig",
    "Strict",
    "SyncConfig",
    "TrajectoryConfig",
    "load_config",
    "parse_config",
]
