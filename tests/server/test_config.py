"""Bad configs are refused with the YAML path, the value and the bound."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

from arcsync_core.errors import ConfigError
from arcsync_core.registry import CONTROLLER_NAMES
from server.config import load_config, parse_config
from server.config.building import build
from tests.paths import CONFIGS
from tests.paths import REFERENCE as REFERENCE_PATH

REFERENCE = yaml.safe_load(REFERENCE_PATH.read_text())


def mutated(path: str, value: Any) -> dict[str, Any]:
    data = copy.deepcopy(REFERENCE)
    node = data
    keys = path.split(".")
    for key in keys[:-1]:
        node = node[int(key)] if key.isdigit() else node[key]
    last = keys[-1]
    node[int(last) if last.isdigit() else last] = value
    return data


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    [
        ("plant.theta1_nominal_v_s2_mm", -0.0025, r"plant\.theta1_nominal_v_s2_mm: -0\.0025: .*greater than 0"),
        (
            "controllers.estimates.theta2_v_s_mm.min",
            [0.2, 0.025, 0.016],
            r"controllers\.estimates\.theta2_v_s_mm: .*min\[0\]: 0\.2 is above max\[0\] 0\.125",
        ),
        (
            "controllers.estimates.d_v.initial",
            [0.0, 1.5, 0.0],
            r"controllers\.estimates\.d_v: .*initial\[1\]: 1\.5 is outside its box \[-1\.0, 1\.0\]",
        ),
        ("sim.command_lag_cycles", 2, r"sim\.command_lag_cycles: 2: .*less than or equal to 1"),
        ("sample_period_s", 0.0, r"sample_period_s: 0\.0: .*greater than 0"),
        ("sample_period_s", -0.001, r"sample_period_s: -0\.001: .*greater than 0"),
        ("controllers.arc.k_v_s_mm", [0.3, float("nan"), 0.3], r"controllers\.arc\.k_v_s_mm\[1\]: nan: .*finite"),
        ("plant.command_limit_v", float("inf"), r"plant\.command_limit_v: inf: .*finite"),
        ("controllers.sync.kp_1_s", [40.0, 35.0], r"controllers\.sync\.kp_1_s: \[40\.0, 35\.0\]: .*at least 3"),
        ("plant.dac_bits", 40, r"plant\.dac_bits: 40: .*less than or equal to 32"),
        ("server.console.scene_hz", 10, r"server\.console: .*plot_hz: 15\.0 Hz must be at most scene_hz 10\.0 Hz"),
    ],
)
def test_bad_values_name_path_value_and_bound(path: str, value: Any, expected: str) -> None:
    with pytest.raises(ConfigError, match=expected):
        parse_config(mutated(path, value), "test.yaml")


def test_unknown_key_is_refused_by_name() -> None:
    data = copy.deepcopy(REFERENCE)
    data["plant"]["theta1_nominal"] = 1.0
    with pytest.raises(ConfigError, match=r"plant\.theta1_nominal: 1\.0: Extra inputs are not permitted"):
        parse_config(data, "test.yaml")


def test_missing_key_is_named() -> None:
    data = copy.deepcopy(REFERENCE)
    del data["controllers"]["arc"]["epsilon_d"]
    with pytest.raises(ConfigError, match=r"controllers\.arc\.epsilon_d: Field required"):
        parse_config(data, "test.yaml")


def test_files_that_are_not_configs(tmp_path: Path) -> None:
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    (tmp_path / "broken.yaml").write_text("plant: [\n")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_config(tmp_path / "list.yaml")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(tmp_path / "broken.yaml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.yaml")


@pytest.mark.parametrize("name", ["reference.yaml", "drift.yaml", "load-change.yaml"])
def test_shipped_configs_load(name: str, configs_dir: Path) -> None:
    cfg, scenario, ctrls = build(configs_dir / name)
    assert set(ctrls) == set(CONTROLLER_NAMES)  # every registered controller (pid, ac, arc and any added)
    assert scenario.sample_period_s == cfg.sample_period_s


def test_the_sim_configs_ship_the_tuned_gains_of_the_reference() -> None:
    """The reference's gains came from a tuning campaign (configs/tune-reference.yaml, whose
    families include the drift and load-change scenarios; issue 14), not the paper's kp 40/35,
    ks 30/25: the drift and load-change configs carry the same controllers, so that a figure on
    any of them is a figure of the gains the README states."""
    for name in ("drift.yaml", "load-change.yaml"):
        other = yaml.safe_load((CONFIGS / name).read_text())
        assert other["controllers"] == REFERENCE["controllers"], name
