"""The HAL registry's factories: ``hal.kind`` → the function that brings that HAL up.

A HAL is one module with a class implementing :class:`server.hal.base.Hal` (inheriting
:class:`~server.hal.base.HalBase` for the capabilities it does not offer) and a factory
``(cfg, config_path, plant, start_mm) -> Hal``, plus one line in
:data:`server.config.hal.HAL_FACTORIES` naming it (``"kind": "module:function"``).  The names
live in the config so that it can refuse an unknown kind without importing a HAL; the factory is
imported here only when the loop brings its HAL up (the CANopen stack is loaded only for CANopen).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import cast

from arcsync_core.errors import ConfigError
from arcsync_core.plant import FloatArray, PlantParams
from server.config import ArcsyncConfig
from server.config.hal import HAL_FACTORIES
from server.hal.base import Hal

HalFactory = Callable[[ArcsyncConfig, str, PlantParams, FloatArray], Hal]
"""Bring up the HAL a config describes: (config, its path for relative files, the plant model,
the start position at rest [mm], (3,)) → a HAL, DISABLED; raises ConfigError on a refusal."""


def hal_factory(kind: str) -> HalFactory:
    """The factory registered for ``kind``; ConfigError if there is none or it cannot be imported."""
    where = HAL_FACTORIES.get(kind)
    if where is None:
        raise ConfigError(f"hal.kind: {kind!r} is not registered (one of {', '.join(HAL_FACTORIES)})")
    module_name, _, function = where.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), function)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"hal.kind: {kind!r}: its factory {where} cannot be loaded: {exc}") from None
    return cast(HalFactory, factory)


def open_hal(cfg: ArcsyncConfig, config_path: str, plant: PlantParams, start_mm: FloatArray) -> Hal:
    """The HAL ``hal.kind`` names, brought up by its registered factory."""
    return hal_factory(cfg.hal.kind)(cfg, config_path, plant, start_mm)
