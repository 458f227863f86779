"""Shared fixtures, and the suite's layers as markers.

The tests are in folders by layer: ``core/`` (numerics, no I/O), ``server/`` (the server's parts
in-process: config, HALs, machine, storage, CLI), ``e2e/`` (a real uvicorn server on 127.0.0.1,
real SQLite, real Chromium).  Every test under ``e2e/`` is marked ``e2e``, so the fast lane is
``bash scripts/test.sh -m "not e2e"``; the whole suite stays the README's test command.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.paths import CANOPEN_VIRTUAL, CONFIGS, REFERENCE, ROOT

E2E_DIR = Path(__file__).resolve().parent / "e2e"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if E2E_DIR in Path(str(item.path)).parents:
            item.add_marker(pytest.mark.e2e)


@pytest.fixture(scope="session")
def root() -> Path:
    """The project root."""
    return ROOT


@pytest.fixture(scope="session")
def configs_dir() -> Path:
    """``configs/``: every shipped config."""
    return CONFIGS


@pytest.fixture(scope="session")
def reference_path() -> Path:
    """The reference scenario's config."""
    return REFERENCE


@pytest.fixture(scope="session")
def canopen_virtual_path() -> Path:
    """The CANopen config on python-can's virtual bus with emulated drives."""
    return CANOPEN_VIRTUAL
