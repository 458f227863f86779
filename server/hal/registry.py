"""The HAL registry: every hardware layer the loop can drive, one line each.

A HAL is one module with a class implementing :class:`server.hal.base.Hal` (inheriting
:class:`~server.hal.base.HalBase` for the capabilities it does not offer) and a factory
``(cfg, config_path, plant, start_mm) -> Hal`` that brings it up, plus one line in ``HALS``
below; ``hal.kind`` in the config names it (``server.config.hal`` lists the names it accepts).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from arcsync_core.plant import FloatArray, PlantParams
from server.config import ArcsyncConfig
from server.hal import sim
from server.hal.base import Hal
from server.hal.canopen import factory as canopen

HalFactory = Callable[[ArcsyncConfig, str, PlantParams, FloatArray], Hal]
"""Bring up the HAL a config describes: (config, its path for relative files, the plant model,
the start position at rest [mm], (3,)) → a HAL, DISABLED; raises ConfigError on a refusal."""

HALS: Mapping[str, HalFactory] = {
    "sim": sim.open_sim_hal,
    "canopen": canopen.open_canopen_hal,
}


def open_hal(cfg: ArcsyncConfig, config_path: str, plant: PlantParams, start_mm: FloatArray) -> Hal:
    """The HAL ``hal.kind`` names, brought up by its registry entry."""
    return HALS[cfg.hal.kind](cfg, config_path, plant, start_mm)
