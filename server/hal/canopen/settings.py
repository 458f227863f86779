"""The CANopen HAL's settings from the config's ``hal.canopen``, with the checks that need more than the file."""

from __future__ import annotations

from pathlib import Path

from arcsync_core.errors import ArcsyncError, ConfigError
from server.config import ArcsyncConfig
from server.config.building import plant_params
from server.hal.canopen.busload import MAX_BUS_LOAD
from server.hal.canopen.drive_emulator import DriveUnits, check_units_match
from server.hal.canopen.hal import CanopenSettings

DEFAULT_EDS = Path(__file__).resolve().parent / "eds" / "arcsync-cia402.eds"
"""arcsync's own EDS of a generic CiA 402 drive (the emulator's, and a start for real drives)."""


MIN_CONSUMER_PERIODS = 10
"""The drives' consumer heartbeat time must span at least this many sample periods."""


def canopen_settings(cfg: ArcsyncConfig, config_path: Path | str) -> CanopenSettings:
    """The CANopen HAL's settings from ``hal.canopen``, with the checks that need more than the
    file: the EDS exists, the bus load is within 70 %, emulated drives' units match the plant.
    Raises ConfigError naming the field, the value and the bound."""
    c = cfg.hal.canopen
    if c is None:
        raise ConfigError(f"{config_path}: hal.canopen: missing (hal.kind is {cfg.hal.kind})")
    eds = DEFAULT_EDS if c.eds_file is None else Path(c.eds_file)
    if not eds.is_absolute():
        eds = Path(config_path).parent / eds
    if not eds.is_file():
        raise ConfigError(f"{config_path}: hal.canopen.eds_file: {c.eds_file!r} ({eds}) does not exist")
    units = DriveUnits(c.units.counts_per_mm, c.units.velocity_units_per_mm_s, c.units.torque_per_mille_per_v)
    settings = CanopenSettings(
        c.interface,
        c.channel,
        c.bitrate_bit_s,
        (c.node_ids[0], c.node_ids[1], c.node_ids[2]),
        eds,
        units,
        c.heartbeat_period_s,
        cfg.sample_period_s,
        c.tpdo_deadline_fraction,
        c.late_tpdo_cycles_to_fault,
        c.sdo_timeout_s,
        c.state_change_timeout_s,
        cfg.plant.command_limit_v,
        master_node_id=c.master_node_id,
        master_heartbeat_s=c.master_heartbeat_ms / 1000,
        consumer_heartbeat_s=c.consumer_heartbeat_ms / 1000,
        quick_stop_deceleration_mm_s2=c.quick_stop_deceleration_mm_s2,
        silence_after_enable_s=None if c.emulator.master_silence is None else c.emulator.master_silence.after_enable_s,
        silence_s=0.0 if c.emulator.master_silence is None else c.emulator.master_silence.silent_s,
        estop_input_bit=None if c.estop_input is None else c.estop_input.bit,
        estop_input_normally_closed=True if c.estop_input is None else c.estop_input.normally_closed,
        estop_input_axes=(0, 1, 2) if c.estop_input is None else tuple(c.estop_input.axes),
    )
    # The drives also take a missing SYNC as a lost master after the consumer time: it must span
    # enough periods that a few late cycles of a busy host are not one.
    if c.consumer_heartbeat_ms / 1000 < MIN_CONSUMER_PERIODS * cfg.sample_period_s:
        raise ConfigError(
            f"{config_path}: hal.canopen.consumer_heartbeat_ms: {c.consumer_heartbeat_ms} must be at "
            f"least {MIN_CONSUMER_PERIODS} sample periods = "
            f"{MIN_CONSUMER_PERIODS * cfg.sample_period_s * 1000:g} ms"
        )
    load = settings.bus_load()
    if load.load > MAX_BUS_LOAD:
        raise ConfigError(
            f"{config_path}: hal.canopen: bus load {100 * load.load:.1f} % exceeds {100 * MAX_BUS_LOAD:.0f} %: "
            f"{load.describe()}; this layout fits up to {load.highest_rate_hz:.0f} Hz at "
            f"{c.bitrate_bit_s / 1000:g} kbit/s (raise bitrate_bit_s or sample_period_s)"
        )
    if c.emulate:
        try:
            check_units_match(plant_params(cfg), units)
        except ArcsyncError as exc:
            raise ConfigError(f"{config_path}: {exc}") from None
    return settings
