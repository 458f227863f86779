"""The machine a config describes, with its HAL brought up: built inside the loop process."""

from __future__ import annotations

import numpy as np

from server.config import ArcsyncConfig
from server.config.building import build
from server.hal.registry import open_hal
from server.machine.machine import Machine
from server.machine.safety import safety_limits


def build_machine(config_path: str) -> tuple[Machine, ArcsyncConfig]:
    """The machine for a config file, and the config (both built in the loop process).

    The HAL is the one ``hal.kind`` names in :mod:`server.hal.registry`, brought up here: with
    ``hal.kind: canopen`` the drives (and, with ``emulate: true``, three emulated drives started
    first on the same in-process virtual bus); a refusal raises ConfigError or
    CanopenStartupError with the reason, and nothing has been enabled.
    """
    cfg, scenario, controllers = build(config_path)
    start_mm = np.asarray(cfg.trajectory.start_mm, dtype=np.float64)
    hal = open_hal(cfg, config_path, scenario.plant, start_mm)
    machine = Machine(
        hal,
        controllers,
        cfg.loop.controller,
        scenario.estimator,
        safety_limits(cfg),
        scenario.sample_period_s,
        cfg.loop.settle_s,
    )
    return machine, cfg
