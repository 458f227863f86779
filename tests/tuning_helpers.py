"""A small campaign's files for the tuning tests: the reference config in a folder of its own
(its data, SQLite and figure there), and a space of two families and tiny budgets."""

from __future__ import annotations

from pathlib import Path

import yaml

from tests.paths import ROOT

FROZEN_REFERENCE = ROOT / "tests" / "core" / "fixtures" / "configs" / "reference.yaml"
"""The reference config with the gains before issue 14 (K 0.3, ε_d 8, γ_d 2): a point of SMALL_SPACE
whatever the shipped config's gains become."""

SMALL_SPACE = {
    "generation": 4,
    "gains": {
        "k_v_s_mm": {"low": 0.15, "high": 0.6, "scale": "log"},
        "epsilon_d": {"low": 2.0, "high": 20.0, "scale": "log"},
        "gamma_d": {"low": 0.5, "high": 5.0, "scale": "log"},
    },
    "families": [
        {"name": "reference"},
        {"name": "heavy", "overrides": {"plant.theta_draw_range": [1.8, 2.2], "plant.coulomb_range_v": [0.4, 0.6]}},
    ],
    "holdout": {"trials": 4},
}


def campaign_files(folder: Path, space: dict[str, object] | None = None) -> tuple[Path, Path]:
    """(config, space) in ``folder``: the frozen reference config with ``server.data_dir: data``."""
    data = yaml.safe_load(FROZEN_REFERENCE.read_text(encoding="utf-8"))
    data["server"]["data_dir"] = "data"
    config = folder / "reference.yaml"
    config.write_text(yaml.safe_dump(data), encoding="utf-8")
    space_path = folder / "space.yaml"
    space_path.write_text(yaml.safe_dump(space or SMALL_SPACE), encoding="utf-8")
    return config, space_path
