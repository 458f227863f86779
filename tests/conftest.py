"""Shared fixtures: the shipped configs, loaded the way the CLI loads them."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture(scope="session")
def reference_path() -> Path:
    return CONFIGS / "reference.yaml"
