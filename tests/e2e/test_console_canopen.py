"""The console on three emulated CANopen drives, in real Chromium.

A module of its own so that no other server runs beside it: two loop processes at SCHED_FIFO and
Chromium's software WebGL on two cores starved the console of the reference server's module,
which is torn down before this one starts.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser import console_frame, launch_or_fail, open_operator
from tests.service_harness import TOKEN, Server


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with launch_or_fail() as b:
        yield b


def test_on_canopen_drives_the_console_enables_them_and_shows_the_bus(
    browser: Any, tmp_path: Path, canopen_virtual_path: Path
) -> None:
    """The console on configs/canopen-virtual.yaml (three emulated drives): Enable brings the
    drives to operation enabled, and the Loop folder shows the bus counters REST reports."""
    import yaml

    data = yaml.safe_load((canopen_virtual_path).read_text())
    data["server"]["data_dir"] = "data"
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump(data, allow_unicode=True))
    srv = Server(config)
    try:
        page = open_operator(browser, srv.url, TOKEN)
        frame = console_frame(page)
        frame.get_by_role("button", name="Enable").click()
        try:
            srv.wait_for(lambda: srv.get("/api/state").json()["state"] == "enabled", 20.0, "enabled")
        except AssertionError as exc:
            events = srv.get("/api/events", params={"limit": 10}).json()
            raise AssertionError(f"{exc}: state {srv.get('/api/state').json()}, events {events}") from None
        frame.get_by_text("Loop", exact=True).click()
        line = frame.get_by_text("CANopen: late TPDO cycles", exact=False).first
        line.wait_for(timeout=15_000)
        bus = srv.get("/api/state").json()["bus"]
        assert bus["cycles"] > 0 and bus["last_emcy"] is None
        assert "last EMCY none" in line.inner_text() and "heartbeat ages" in line.inner_text()
        page.context.close()
    finally:
        srv.stop()
