"""Shared fixtures, and the suite's layers as markers.

The tests are in folders by layer: ``core/`` (numerics, no I/O), ``server/`` (the server's parts
in-process: config, HALs, machine, storage, CLI), ``e2e/`` (a real uvicorn server on 127.0.0.1,
real SQLite, real Chromium).  Every test under ``e2e/`` is marked ``e2e``, so the fast lane is
``bash scripts/test.sh -m "not e2e"``; the whole suite stays the README's test command.

Tests marked ``slow`` run minutes of real-time motion (the 200-cycle program: ~7 min) and would
push the suite past its 15-minute budget: they are skipped, saying so, unless ``ARCSYNC_SLOW=1``
(``ARCSYNC_SLOW=1 bash scripts/test.sh -m slow`` runs just them).
"""

from __future__ import annotations

import gc
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.paths import CANOPEN_VIRTUAL, CONFIGS, REFERENCE, ROOT

E2E_DIR = Path(__file__).resolve().parent / "e2e"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    run_slow = os.environ.get("ARCSYNC_SLOW") == "1"
    for item in items:
        if E2E_DIR in Path(str(item.path)).parents:
            item.add_marker(pytest.mark.e2e)
        if not run_slow and item.get_closest_marker("slow") is not None:
            item.add_marker(pytest.mark.skip(reason="slow (minutes of real-time motion): run with ARCSYNC_SLOW=1"))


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


@pytest.fixture
def quiet_collector() -> Iterator[None]:
    """The cyclic garbage collector collected once, then off, for a test whose own process is a
    real-time party on a bus (a CANopen master or emulated drives on heartbeats of 50-200 ms).

    The product's loop process collects and freezes before it brings drives up for the same
    reason; here it is the test process, whose heap after hundreds of tests makes one full
    collection a pause of a few hundred ms: twice, in CI, the first test of a CANopen file saw
    its drives and its master each take the other for silent (310-374 ms without a heartbeat).
    """
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
