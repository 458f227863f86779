"""The machine a config describes, with its HAL brought up: built inside the loop process."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def build_machine(config_path: str) -> tuple[Any, Any]:
    """The machine for a config file, and the config (both built in the loop process).

    With ``hal.kind: canopen`` the drives are brought up here (and, with ``emulate: true``, three
    emulated drives started first on the same in-process virtual bus); a refusal raises
    ConfigError or CanopenStartupError with the reason, and nothing has been enabled.
    """
    from server.config import build
    from server.machine.machine import Machine
    from server.machine.safety import safety_limits

    cfg, scenario, controllers = build(config_path)
    start_mm = np.asarray(cfg.trajectory.start_mm, dtype=np.float64)
    hal: Any
    if cfg.hal.kind == "canopen":
        hal = _canopen_hal(cfg, config_path, scenario.plant, start_mm)
    else:
        from server.hal.sim import FaultSpec, SimHal

        faults = tuple(FaultSpec(f.kind, f.axis, f.at_s, f.jump_mm) for f in cfg.sim.faults)
        hal = SimHal.from_seed(
            scenario.plant,
            scenario.sample_period_s,
            cfg.sim.seed,
            trial=cfg.sim.trial,
            faults=faults,
            start_mm=start_mm,
            command_lag_cycles=cfg.sim.command_lag_cycles,
        )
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


def _canopen_hal(cfg: Any, config_path: str, plant: Any, start_mm: FloatArray) -> Any:
    """Bring up the CANopen HAL of ``cfg`` (and its emulated drives, if it asks for them)."""
    from server.hal.canopen.drive_emulator import DriveEmulator
    from server.hal.canopen.hal import CanopenHal, EmulatedCanopenHal
    from server.hal.canopen.settings import canopen_settings

    settings = canopen_settings(cfg, config_path)
    c = cfg.hal.canopen
    hal: CanopenHal
    if c.emulate:
        # The virtual bus exists only inside one process: the drives live beside the loop.
        ids = settings.node_ids if c.emulator.node_ids is None else tuple(c.emulator.node_ids)
        emulator = DriveEmulator(
            plant,
            settings.sample_period_s,
            ids,
            settings.eds_path,
            settings.units,
            channel=settings.channel,
            interface=settings.interface,
            seed=cfg.sim.seed,
            trial=cfg.sim.trial,
            start_mm=start_mm,
            refuse_mode_axes=tuple(c.emulator.refuse_mode_axes),
        )
        hal = EmulatedCanopenHal(settings, emulator)
    else:
        hal = CanopenHal(settings)
    try:
        hal.start()
    except BaseException:
        if isinstance(hal, EmulatedCanopenHal):
            hal.emulator.close()
        raise
    return hal
