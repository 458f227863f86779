"""Where the project's files are, for tests that need them at import time (fixtures in conftest.py wrap these)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
"""The project root: ``configs/``, ``web_assets/`` and ``artifacts/`` are under it."""
CONFIGS = ROOT / "configs"
REFERENCE = CONFIGS / "reference.yaml"
"""The reference scenario's config, the one every headline number is measured on."""
CANOPEN_VIRTUAL = CONFIGS / "canopen-virtual.yaml"
TUNE_SPACE_PREFIX = "tune-"
"""``configs/tune-*.yaml`` are the space files of ``arcsync tune``, not configs."""


def shipped_configs() -> list[Path]:
    """Every config in ``configs/`` (the tune space files left out)."""
    return sorted(p for p in CONFIGS.glob("*.yaml") if not p.name.startswith(TUNE_SPACE_PREFIX))


ARTIFACTS = ROOT / "artifacts"
