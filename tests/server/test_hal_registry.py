"""The HAL registry and the optional capabilities the Hal protocol declares."""

from __future__ import annotations

import typing

import numpy as np
import pytest

from arcsync_core.errors import ConfigError
from server.config import HalConfig
from server.config.building import build
from server.config.hal import HAL_FACTORIES
from server.hal.base import HalBase
from server.hal.canopen.factory import open_canopen_hal
from server.hal.registry import hal_factory, open_hal
from server.hal.sim import SimHal, open_sim_hal
from tests.paths import REFERENCE


def test_every_registered_hal_kind_is_accepted_by_the_config_and_its_factory_loads() -> None:
    kinds = typing.get_args(HalConfig.model_fields["kind"].annotation)
    assert tuple(HAL_FACTORIES) == kinds == ("sim", "canopen")
    assert hal_factory("sim") is open_sim_hal and hal_factory("canopen") is open_canopen_hal


def test_an_unregistered_or_broken_factory_is_refused_naming_it(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ConfigError, match="'nope' is not registered"):
        hal_factory("nope")
    monkeypatch.setitem(HAL_FACTORIES, "broken", "server.hal.sim:no_such_factory")
    with pytest.raises(ConfigError, match=r"server\.hal\.sim:no_such_factory cannot be loaded"):
        hal_factory("broken")


def test_the_sim_entry_opens_the_configs_sim_hal_with_its_capabilities() -> None:
    cfg, scenario, _ = build(REFERENCE)
    hal = open_hal(cfg, str(REFERENCE), scenario.plant, np.asarray(cfg.trajectory.start_mm))
    assert isinstance(hal, SimHal)
    assert hal.command_lag_cycles == cfg.sim.command_lag_cycles == 0
    assert hal.counters is None and not hal.reports_emcy and hal.last_emcy is None
    assert hal.can_inject and hal.inject_options == frozenset()
    hal.close()


def test_a_hal_without_the_optional_capabilities_says_so() -> None:
    bare = HalBase()
    assert (bare.command_lag_cycles, bare.counters, bare.reports_emcy, bare.last_emcy) == (0, None, False, None)
    assert not bare.can_inject and bare.inject_options == frozenset()
    with pytest.raises(NotImplementedError, match="cannot inject faults"):
        bare.inject("drive_fault", 0)
