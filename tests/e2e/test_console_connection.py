"""The console's connection over time, in real Chromium against the real server: pages left alone
for a minute, pages loaded again and again, and a connection cut under an operator's hands.

- 20 watcher page loads: every one draws live plots (a viser buffer woken off its loop's thread
  once left a client's charts empty until a reload).  How fast is the service bench's figure
  (``arcsync bench console-load``); here every load must get there at all.
- A watcher page and an operator page left untouched for a minute: the watcher's plots still move
  and its header says live; the operator types targets and presses Go, and the move runs.
- A connection cut between the browser and the server (a forwarder in between, both ends real):
  the whole page says "Disconnected — reconnecting" with its E-STOP still usable, the console
  reconnects by itself, the targets typed before the cut are still in their fields, and Go moves
  to them.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest

from server.bench.browser import PLOTS_LIVE_INIT_JS, VIEWPORT, plots_live
from tests.browser import console_frame, launch_or_fail, open_operator
from tests.cut_proxy import cut_proxy
from tests.service_harness import TOKEN, Server, write_config

WATCHER_LOADS = 20
PLOTS_TIMEOUT_S = 10.0
"""How long a load may take to show live plots here [s]; the 2 s target is the benchmark's."""
MINUTE_S = 68.0
"""A minute and more untouched, ending 8 s after one of uvicorn's 20 s WebSocket pings [s]."""
RECONNECT_TIMEOUT_S = 20.0
"""How long the console may take to reconnect after a cut [s] (viser retries every second)."""
LINK_DOWN_S = 4.0
"""How long the link stays down after the cut [s]: long enough to see (viser retries at once)."""
TARGETS = ("12", "24", "36")
"""Targets an operator types [mm], inside the reference config's soft limits."""

SIGNATURES_JS = """
() => Array.from(document.querySelectorAll(".uplot canvas"), (canvas) => {
  if (!canvas.width || !canvas.height) return null;
  const data = canvas.getContext("2d").getImageData(0, 0, canvas.width, canvas.height).data;
  let h = 0;
  for (let i = 0; i < data.length; i += 16) h = (h * 31 + data[i] + data[i + 1] * 7 + data[i + 2] * 13) | 0;
  return h;
})
"""


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(write_config(tmp_path_factory.mktemp("console-connection"), server={"data_dir": "data"}))
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with launch_or_fail() as b:
        yield b


def _viser_frame(page: Any, timeout_s: float = 30.0) -> Any:
    """The console's frame (``/viser/``) of a landing page, once it is navigating there."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for frame in page.frames:
            if "/viser" in frame.url:
                return frame
        page.wait_for_timeout(50)
    raise AssertionError("the landing page never framed the console")


def _wait(predicate: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:g} s: {what}")
        time.sleep(0.05)


def _watcher(browser: Any, url: str) -> Any:
    """A fresh context without the token, on the landing page, with the plots' clock armed."""
    context = browser.new_context(viewport=VIEWPORT)
    context.add_init_script(PLOTS_LIVE_INIT_JS)
    page = context.new_page()
    page.goto(url + "/")
    return page


def _plots_live_ms(page: Any) -> float | None:
    try:
        return plots_live(_viser_frame(page).evaluate("window.arcsyncPlots || null"))
    except Exception:  # the frame is still navigating: its window is not there yet
        return None


def _type_targets(frame: Any, values: tuple[str, str, str]) -> None:
    for axis, value in enumerate(values):
        field = frame.get_by_label(f"target axis {axis} [mm]", exact=True)
        field.fill(value)
        field.press("Tab")
    duration = frame.get_by_label("duration [s]", exact=True)
    duration.fill("1")
    duration.press("Tab")


def _go_and_wait(server: Server, frame: Any) -> dict[str, Any]:
    """Press Go; the move it queued, once it is done."""
    before = len(server.get("/api/moves").json())
    frame.get_by_role("button", name="Go").click()
    try:
        _wait(lambda: len(server.get("/api/moves").json()) > before, 10.0, "Go to queue a move")
    except AssertionError as exc:
        said = frame.locator("[data-testid=message]").inner_text()
        raise AssertionError(f"{exc}; the console said {said!r}, the machine is {server.state()['state']}") from None
    move = server.get("/api/moves").json()[0]
    return server.wait_move(int(move["id"]), timeout_s=20.0)


def test_every_one_of_twenty_watcher_loads_draws_live_plots(server: Server, browser: Any) -> None:
    times_ms: list[float | None] = []
    for _ in range(WATCHER_LOADS):
        page = _watcher(browser, server.url)
        try:
            deadline = time.monotonic() + PLOTS_TIMEOUT_S + 5.0  # + the frame's own load
            while (live := _plots_live_ms(page)) is None and time.monotonic() < deadline:
                time.sleep(0.1)
            times_ms.append(live)
        finally:
            page.context.close()
    late = [t for t in times_ms if t is None or t > PLOTS_TIMEOUT_S * 1e3]
    assert not late, f"ms from load to live plots, per load: {times_ms}"
    assert "publishing a frame failed" not in server.read_log()


def test_pages_left_untouched_for_a_minute_still_work(server: Server, browser: Any) -> None:
    watcher = _watcher(browser, server.url)
    operator = open_operator(browser, server.url, TOKEN)
    try:
        _wait(lambda: _plots_live_ms(watcher) is not None, PLOTS_TIMEOUT_S + 5.0, "the watcher's plots")
        time.sleep(MINUTE_S)
        # The watcher: its plots still move, and its header calls the console live.
        frame = _viser_frame(watcher)
        first = frame.evaluate(SIGNATURES_JS)
        _wait(lambda: all(a != b for a, b in zip(frame.evaluate(SIGNATURES_JS), first, strict=True)), 5.0, "plots")
        assert watcher.locator("#freshness").get_attribute("data-stale") == "false"
        # The operator: targets typed now, Go, and the move runs to them.  (Enabled only now, over
        # REST: an enabled machine left a minute is one host stall from a loop_stalled trip.)
        server.enable()
        console = console_frame(operator)
        _type_targets(console, TARGETS)
        move = _go_and_wait(server, console)
        assert move["state"] == "done", move
        assert move["targets_mm"] == [float(t) for t in TARGETS]
    finally:
        watcher.context.close()
        operator.context.close()


def test_a_cut_connection_says_so_reconnects_and_keeps_what_was_typed(server: Server, browser: Any) -> None:
    with cut_proxy(server.port) as proxy:
        page = open_operator(browser, proxy.url, TOKEN)
        try:
            console = console_frame(page)
            typed = tuple(str(float(t) + 1.5) for t in TARGETS)
            _type_targets(console, typed)  # type: ignore[arg-type]
            time.sleep(1.0)  # the fields' updates reach the server
            overlay = page.locator("#disconnected")
            assert overlay.is_hidden()
            assert proxy.cut(down_s=LINK_DOWN_S) > 0
            overlay.wait_for(state="visible", timeout=10_000)
            assert "Disconnected — reconnecting" in overlay.inner_text()
            page.locator("#estop").click(trial=True)  # the E-STOP is not under the overlay
            overlay.wait_for(state="hidden", timeout=RECONNECT_TIMEOUT_S * 1e3)
            fields = [console.get_by_label(f"target axis {axis} [mm]", exact=True) for axis in range(3)]
            _wait(lambda: tuple(f.input_value() for f in fields) == typed, 10.0, f"the typed targets {typed} back")
            server.enable()
            move = _go_and_wait(server, console)
            assert move["state"] == "done", move
            assert move["targets_mm"] == [float(t) for t in typed]
        finally:
            page.context.close()
