"""The CANopen HAL's registry entry: bring up the drives ``hal.canopen`` describes.

The heavy imports (python-can, canopen) wait for the call, so a sim-only process never loads them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from arcsync_core.plant import FloatArray, PlantParams
from server.config import ArcsyncConfig

if TYPE_CHECKING:
    from server.hal.canopen.hal import CanopenHal


def open_canopen_hal(cfg: ArcsyncConfig, config_path: str, plant: PlantParams, start_mm: FloatArray) -> CanopenHal:
    """Bring up the CANopen HAL of ``cfg`` (and, with ``emulate: true``, three emulated drives on
    the same in-process virtual bus first; their plant starts at rest at ``start_mm`` [mm], (3,)).
    A refusal raises ConfigError or CanopenStartupError with the reason; nothing is enabled."""
    from server.hal.canopen.drive_emulator import DriveEmulator
    from server.hal.canopen.hal import CanopenHal, EmulatedCanopenHal
    from server.hal.canopen.settings import canopen_settings

    settings = canopen_settings(cfg, config_path)
    c = cfg.hal.canopen
    assert c is not None  # canopen_settings refused a config without the section
    hal: CanopenHal
    if c.emulate:
        # The virtual bus exists only inside one process: the drives live beside the loop.
        own = c.emulator.node_ids  # validated: three ids
        ids = settings.node_ids if own is None else (own[0], own[1], own[2])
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
