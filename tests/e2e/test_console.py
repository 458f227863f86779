"""The operator console in real Chromium (Playwright driving Debian's /usr/bin/chromium) against the
real server: landing page, token, viser through the relay, and the controls acting through REST's
service layer.  Every effect is checked over REST, never through the console's own display alone.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from datetime import datetime
from typing import Any

import pytest

from tests.browser import console_frame, launch_or_fail, open_operator, settle, unlock
from tests.paths import ARTIFACTS
from tests.service_harness import TOKEN, Server, write_config


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(write_config(tmp_path_factory.mktemp("console"), sim={"fault_endpoint": True}))
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with launch_or_fail() as b:
        yield b


@pytest.fixture
def open_console(browser: Any, server: Server) -> Iterator[Any]:
    """``open_console()`` gives a page with the console unlocked; every page is closed after the test
    (a page left open keeps rendering WebGL, in software here, and slows the next test's browser)."""
    pages: list[Any] = []

    def open_page(through_the_strip: bool = False) -> Any:
        """``through_the_strip``: the token typed in the landing page's strip, as an operator
        does (the read-only console first); otherwise the context holds the cookie already."""
        page = (unlock if through_the_strip else open_operator)(browser, server.url, TOKEN)
        pages.append(page)
        return page

    yield open_page
    for page in pages:
        page.context.close()


@pytest.fixture
def machine(server: Server) -> Server:
    """The server with its machine disabled and no latched state left by an earlier test."""
    state = server.get("/api/state").json()["state"]
    if state in ("fault", "estop"):
        assert server.post("/api/reset").status_code == 200
    server.post("/api/disable")
    wait_for(lambda: server.get("/api/state").json()["state"] == "disabled", 5.0)
    return server


def wait_for(predicate: Any, timeout_s: float, every_s: float = 0.02) -> float:
    """Poll until ``predicate()`` is true; the seconds it took.  Fails the test on timeout."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"not within {timeout_s} s")
        time.sleep(every_s)
    return time.monotonic() - t0


def test_a_move_from_the_form_reaches_its_targets_and_is_listed(machine: Server, open_console: Any) -> None:
    page = open_console(through_the_strip=True)
    frame = console_frame(page)
    frame.get_by_role("button", name="Enable").click()
    wait_for(lambda: machine.get("/api/state").json()["state"] == "enabled", 5.0)
    for axis in range(3):
        field = frame.get_by_label(f"target axis {axis} [mm]")
        field.fill("30")
        field.press("Tab")
    duration = frame.get_by_label("duration [s]")
    duration.fill("2")
    duration.press("Tab")
    frame.get_by_role("button", name="Go").click()
    wait_for(lambda: machine.get("/api/state").json()["state"] == "moving", 5.0)
    time.sleep(0.9)  # mid-move: the screenshot an operator would see
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console-mid-move.png"))
    wait_for(lambda: machine.get("/api/state").json()["state"] == "enabled", 10.0)
    positions = machine.get("/api/state").json()["positions_mm"]
    assert all(abs(x - 30.0) < 0.05 for x in positions), positions
    moves = machine.get("/api/moves").json()
    assert moves[0]["targets_mm"] == [30.0, 30.0, 30.0] and moves[0]["duration_s"] == 2.0
    # The run appears in the console's run list, with its state.
    wait_for(lambda: machine.get("/api/runs").json()[0]["state"] == "done", 5.0)
    run_id = machine.get("/api/runs").json()[0]["id"]
    frame.get_by_role("cell", name=str(run_id), exact=True).first.wait_for(timeout=10_000)
    assert frame.get_by_role("link", name="CSV").first.get_attribute("href") == f"/api/runs/{run_id}/trace.csv"
    events = machine.get("/api/events", params={"kind": "write", "limit": 10000}).json()
    assert any(e["actor"] == "console" and e["message"].startswith("queue move") for e in events)
    # All of it came from this server: the console works with no network at all.
    assert page.context.offsite_requests == []


def _move_running(machine: Server) -> dict[str, Any]:
    assert machine.post("/api/enable").status_code == 200
    # Long enough that the click surely lands during it, however busy the browser is.
    move = machine.post("/api/moves", {"targets_mm": [90, 90, 90], "duration_s": 12.0}).json()
    wait_for(lambda: machine.get("/api/state").json()["state"] == "moving", 5.0)
    return dict(move)


def _press(page: Any, locator: Any) -> float:
    """Move the mouse onto ``locator`` and press it; the monotonic time the press was sent."""
    # A folder that was just opened is still animating: wait until the button stops moving, or
    # the press lands where it was a frame ago.
    locator.scroll_into_view_if_needed()
    box = locator.bounding_box()
    for _ in range(50):
        time.sleep(0.05)
        again = locator.bounding_box()
        if again == box:
            break
        box = again
    assert box is not None
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    t0 = time.monotonic()
    page.mouse.down()
    return t0


def test_estop_clicked_during_a_move_is_reported_by_rest_at_once(machine: Server, open_console: Any) -> None:
    page = open_console()
    estop = page.locator("#estop")  # the header's, always visible; it acts on press
    move = _move_running(machine)
    t0 = _press(page, estop)
    wait_for(lambda: machine.get("/api/state").json()["state"] == "estop", 2.0, every_s=0.002)
    seen_s = time.time()
    total = time.monotonic() - t0
    page.mouse.up()
    # The browser renders WebGL in software here (SwiftShader on a shared 2-core machine), so its
    # main thread takes one frame (~80-120 ms) to get to any input. The page records when it
    # handled the press; from there to REST reporting estop is the console's own path (page →
    # REST → service → loop). Typically 10-60 ms, but a test is no stopwatch on this shared host
    # (a full CI run once took 114 ms): the bounds here say "at once, not after a timeout or a
    # retry"; how fast belongs in a benchmark.
    handled_ms = page.evaluate("window.arcsyncLastEstop.handled_ms")
    after_handling = seen_s - handled_ms / 1e3
    assert after_handling <= 0.5, f"REST reported estop {1e3 * after_handling:.0f} ms after the page handled it"
    assert total <= 1.0, f"REST reported estop {1e3 * total:.0f} ms after the press was sent"
    state = machine.get("/api/state").json()
    assert state["command_v"] == [0.0, 0.0, 0.0]
    wait_for(lambda: machine.get(f"/api/moves/{move['id']}").json()["state"] == "aborted", 2.0)
    # Every connected console is told, and enabling is refused until a reset.
    console_frame(page).get_by_text("All axes stopped", exact=False).first.wait_for(timeout=5_000)
    assert machine.post("/api/enable").status_code == 409
    last = machine.get("/api/events", params={"kind": "write", "limit": 10000}).json()[-1]
    assert last["message"] == "estop" and last["actor"] == "console"  # the page's cookie, not a bearer token


def test_the_panels_estop_acts_on_press(machine: Server, open_console: Any) -> None:
    page = open_console()
    move = _move_running(machine)
    since = machine.get("/api/events", params={"limit": 10000}).json()[-1]["id"]
    # Pressed and held: the machine is in estop before the button is released.
    _press(page, console_frame(page).get_by_role("button", name="E-STOP"))
    wait_for(lambda: machine.get("/api/state").json()["state"] == "estop", 1.0, every_s=0.005)
    page.mouse.up()
    wait_for(lambda: machine.get(f"/api/moves/{move['id']}").json()["state"] == "aborted", 2.0)
    time.sleep(0.5)  # the release's click, and any hold tick, find it stopped already
    events = machine.get("/api/events", params={"kind": "write", "since_id": since, "limit": 10000}).json()
    estops = [e for e in events if e["message"] == "estop" and e["actor"] == "console"]
    assert events[-1]["message"] == "estop" and events[-1]["actor"] == "console"
    assert len(estops) == 1  # one press, one audited e-stop


def test_a_bad_gain_shows_the_servers_message_and_changes_nothing(machine: Server, open_console: Any) -> None:
    before = machine.get("/api/gains").json()
    page = open_console()
    frame = console_frame(page)
    field = frame.get_by_label("kp_1_s[0]")
    field.wait_for()
    field.fill("-5")
    field.press("Tab")
    frame.get_by_role("button", name="Apply gains").click()
    message = frame.get_by_text("is below its bound", exact=False).first
    message.wait_for(timeout=10_000)
    assert "kp_1_s[0]" in message.inner_text() and "-5" in message.inner_text()
    after = machine.get("/api/gains").json()
    assert after["gains"] == before["gains"] and after["applied_tick"] == before["applied_tick"]
    # The input shows the value in force again, not the refused one.
    expect_value = f"{before['gains']['kp_1_s'][0]:g}"
    wait_for(lambda: field.input_value() == expect_value, 5.0)


def test_a_good_gain_applies_and_reports_its_tick(machine: Server, open_console: Any) -> None:
    before = machine.get("/api/gains").json()
    new = before["gains"]["kp_1_s"][1] + 1.0
    page = open_console()
    frame = console_frame(page)
    field = frame.get_by_label("kp_1_s[1]")
    field.wait_for()
    field.fill(f"{new:g}")
    field.press("Tab")
    frame.get_by_role("button", name="Apply gains").click()
    frame.get_by_text("at loop tick", exact=False).first.wait_for(timeout=10_000)
    after = machine.get("/api/gains").json()
    assert after["gains"]["kp_1_s"][1] == pytest.approx(new)
    assert after["applied_tick"] > before["applied_tick"]
    # Put it back for the other tests.
    patch = {"gains": {"kp_1_s": before["gains"]["kp_1_s"]}}
    assert machine.http.patch("/api/gains", json=patch, headers={"Authorization": f"Bearer {TOKEN}"}).is_success


OPERATOR_CONTROLS = ("E-STOP", "Enable", "Disable", "Reset", "Go", "Stop", "Apply gains", "Switch controller")


def _gain_field(frame: Any, name: str) -> Any:
    field = frame.get_by_label(name, exact=True)
    field.wait_for(timeout=30_000)
    return field


def test_two_operators_type_apart_apply_together_and_a_watcher_only_watches(
    machine: Server, open_console: Any, browser: Any
) -> None:
    """Two browsers with the token each type in their own fields; what one applies is shown in
    force on both.  A third without the token sees the console read-only: the move live, no control."""
    before = machine.get("/api/gains").json()
    old = before["gains"]["kp_1_s"][2]
    new = old + 1.5
    first, second = open_console(), open_console()
    one, two = console_frame(first), console_frame(second)
    field_one, field_two = _gain_field(one, "kp_1_s[2]"), _gain_field(two, "kp_1_s[2]")
    wait_for(lambda: field_two.input_value() == f"{old:g}", 10.0)
    field_one.fill(f"{new:g}")
    time.sleep(1.0)  # long enough for a shared field to have carried the typing over
    assert field_two.input_value() == f"{old:g}"
    assert field_one.input_value() == f"{new:g}"
    one.get_by_role("button", name="Apply gains").click()
    wait_for(lambda: machine.get("/api/gains").json()["gains"]["kp_1_s"][2] == pytest.approx(new), 10.0)
    wait_for(lambda: field_two.input_value() == f"{new:g}", 10.0)  # in force on the other console too
    assert field_one.input_value() == f"{new:g}"

    watcher_context = browser.new_context()
    try:
        watcher = watcher_context.new_page()
        watcher.goto(machine.url + "/")
        console_frame(watcher).get_by_text("no control acts from here", exact=False).wait_for(timeout=60_000)
        settle(watcher)
        # A wrong token is refused with the server's message and the console stays read-only.
        watcher.get_by_label("Write token").fill("not-the-token-at-all")
        watcher.get_by_role("button", name="Unlock console").click()
        watcher.get_by_text("not the write token", exact=False).wait_for()
        frame = console_frame(watcher)
        frame.get_by_text("no control acts from here", exact=False).wait_for(timeout=60_000)
        for page in (first, second, watcher):
            who = console_frame(page).get_by_text("3 consoles connected", exact=False).first
            who.wait_for(timeout=10_000)
        who_text = console_frame(first).get_by_text("operators (token)", exact=False).first.inner_text()
        assert who_text.count("#") == 3 and "watchers: none" not in who_text
        # Nothing to act with: no operator button, no field, no checkbox.
        for name in OPERATOR_CONTROLS:
            assert frame.get_by_role("button", name=name, exact=True).count() == 0, name
        assert frame.get_by_role("textbox").count() == 0
        assert frame.get_by_role("checkbox").count() == 0
        # The move is seen live: the badge turns to moving and the freshness line's tick advances.
        badge = frame.locator("[data-testid=state-badge]")
        move = _move_running(machine)
        wait_for(lambda: badge.get_attribute("data-state") == "moving", 10.0)
        tick = int(frame.locator("[data-testid=freshness]").get_attribute("data-tick") or 0)
        wait_for(lambda: int(frame.locator("[data-testid=freshness]").get_attribute("data-tick") or 0) > tick, 5.0)
        assert watcher.locator("#freshness").get_attribute("data-stale") == "false"
        assert machine.post("/api/stop").status_code == 200
        wait_for(lambda: machine.get(f"/api/moves/{move['id']}").json()["state"] in ("done", "aborted"), 10.0)
    finally:
        watcher_context.close()
        patch = {"gains": {"kp_1_s": before["gains"]["kp_1_s"]}}
        assert machine.http.patch("/api/gains", json=patch, headers={"Authorization": f"Bearer {TOKEN}"}).is_success


def test_typed_targets_are_applied_as_typed_or_refused_with_the_servers_message(
    machine: Server, open_console: Any
) -> None:
    page = open_console()
    frame = console_frame(page)
    frame.get_by_role("button", name="Enable").click()
    wait_for(lambda: machine.get("/api/state").json()["state"] == "enabled", 5.0)
    moves_before = len(machine.get("/api/moves").json())
    start = machine.get("/api/state").json()["positions_mm"]
    fields = [frame.get_by_label(f"target axis {axis} [mm]", exact=True) for axis in range(3)]
    message = frame.locator("[data-testid=message]")

    def go(values: tuple[str, str, str]) -> str:
        for field, value in zip(fields, values, strict=True):
            field.fill(value)
            field.press("Tab")
        for field, value in zip(fields, values, strict=True):
            assert field.input_value() == value  # never rewritten (viser's number field clamped 120 to 105)
        shown = message.inner_text()
        frame.get_by_role("button", name="Go").click()
        wait_for(lambda: message.inner_text() != shown, 10.0)
        return str(message.inner_text())

    # Above the soft max: REST's own refusal, word for word, and nothing moves.
    rest = machine.post("/api/moves", {"targets_mm": [120, 10, 10], "duration_s": 1.0})
    assert rest.status_code in (409, 422) and "105" in rest.json()["detail"]  # the soft max, as in the issue
    said = go(("120", "10", "10"))
    assert "Go refused" in said and rest.json()["detail"] in said, (said, rest.json())
    # Blank and non-numbers: refused by name, never "the last value".
    said = go(("", "10", "10"))
    assert "Go refused" in said and "target axis 0 [mm]: blank" in said, said
    said = go(("10", "1e3x", "10"))
    assert "Go refused" in said and "target axis 1 [mm]" in said and "not a number" in said, said
    time.sleep(0.5)
    assert len(machine.get("/api/moves").json()) == moves_before
    assert machine.get("/api/state").json()["positions_mm"] == pytest.approx(start, abs=1e-3)
    # Scientific notation is read as typed: what is applied is what was typed (slowly enough
    # from wherever an earlier test left the axes).
    duration = frame.get_by_label("duration [s]", exact=True)
    duration.fill("5e0")
    duration.press("Tab")
    said = go(("4e-5", "1e1", "2.5e0"))
    assert "queued" in said, said
    move = machine.get("/api/moves").json()[0]
    assert move["targets_mm"] == [4e-5, 10.0, 2.5] and move["duration_s"] == 5.0
    wait_for(lambda: machine.get(f"/api/moves/{move['id']}").json()["state"] == "done", 20.0)


def test_a_console_whose_updates_stop_says_it_is_stale(machine: Server, open_console: Any) -> None:
    page = open_console()
    freshness = page.locator("#freshness")
    wait_for(lambda: freshness.get_attribute("data-stale") == "false", 10.0)
    # Stop the API process (the console's publisher and relay): the page must say so by itself.
    os.kill(machine.proc.pid, signal.SIGSTOP)
    try:
        # Polled in the page (its own clock), not over this process's Playwright round trips.
        stale = page.evaluate(
            """() => new Promise((resolve) => {
                 const t0 = performance.now();
                 const poll = () => {
                   const el = document.getElementById("freshness");
                   if (el.dataset.stale === "true") resolve({ms: performance.now() - t0, text: el.textContent});
                   else if (performance.now() - t0 > 5000) resolve({ms: null, text: el.textContent});
                   else setTimeout(poll, 20);
                 };
                 poll();
               })"""
        )
    finally:
        os.kill(machine.proc.pid, signal.SIGCONT)
    assert stale["ms"] is not None and stale["ms"] <= 2000.0, stale
    assert "STALE" in stale["text"]
    wait_for(lambda: freshness.get_attribute("data-stale") == "false", 15.0)  # and live again after


def test_hold_to_jog_moves_all_axes_and_stops_when_released(machine: Server, open_console: Any) -> None:
    page = open_console()
    frame = console_frame(page)
    assert machine.post("/api/enable").status_code == 200
    start = machine.get("/api/state").json()["positions_mm"]
    plus = frame.get_by_role("button", name="Jog +")
    if not plus.is_visible():
        frame.get_by_text("Jog (all axes together)").click()  # the folder starts collapsed
    plus.wait_for()
    _press(page, plus)
    wait_for(lambda: machine.get("/api/state").json()["state"] == "moving", 3.0)
    time.sleep(1.0)
    page.mouse.up()
    # Released: the renewals stop and the dead-man interval (0.3 s) plus the ramp end the jog.
    wait_for(lambda: machine.get("/api/state").json()["state"] == "enabled", 3.0)
    end = machine.get("/api/state").json()["positions_mm"]
    moved = [b - a for a, b in zip(start, end, strict=True)]
    assert all(m > 3.0 for m in moved), moved  # ~1 s at 10 mm/s, all axes together
    assert max(moved) - min(moved) < 0.05
    time.sleep(0.5)
    assert machine.get("/api/state").json()["positions_mm"] == pytest.approx(end, abs=0.02)  # and it stays


def test_a_jog_tap_stops_on_release_not_on_the_dead_man(machine: Server, open_console: Any) -> None:
    """A 0.3 s tap of Jog + at 50 mm/s: the release is sent when the button comes up, so the axes
    move no more than the speed × (the time the server saw between start and release + the
    braking time), where the 0.3 s dead-man alone would add another 0.3 s at full speed."""
    page = open_console()
    frame = console_frame(page)
    assert machine.post("/api/enable").status_code == 200
    since = machine.get("/api/events", params={"limit": 10000}).json()[-1]["id"]
    plus = frame.get_by_role("button", name="Jog +")
    if not plus.is_visible():
        frame.get_by_text("Jog (all axes together)").click()  # the folder starts collapsed
    plus.wait_for()
    speed = frame.get_by_label("jog speed [mm/s]")
    speed.fill("50")
    speed.press("Tab")
    start = machine.get("/api/state").json()["positions_mm"]
    _press(page, plus)
    time.sleep(0.3)
    page.mouse.up()
    wait_for(lambda: machine.get("/api/state").json()["state"] == "enabled", 3.0)
    end = machine.get("/api/state").json()["positions_mm"]
    events = machine.get("/api/events", params={"since_id": since, "limit": 1000}).json()
    begun = next(e for e in events if e["message"] == "jog start")
    released = next(e for e in events if e["message"] == "jog release")
    assert begun["actor"] == released["actor"] == "console"
    assert begun["after"]["speed_mm_s"] == 50.0
    held_s = (datetime.fromisoformat(released["ts"]) - datetime.fromisoformat(begun["ts"])).total_seconds()
    braking_s = 50.0 / 500.0  # safety.stop_deceleration_mm_s2 of the reference
    moved = [b - a for a, b in zip(start, end, strict=True)]
    assert all(m > 0.5 for m in moved), moved
    assert max(moved) <= 50.0 * (held_s + braking_s) + 0.5, (moved, held_s)
    assert max(moved) - min(moved) < 0.1  # together, within a tenth of the 1 mm sync trip


def test_on_a_locked_page_the_estop_and_esc_stop_a_moving_machine(machine: Server, browser: Any) -> None:
    """No cookie (a fresh page, or after Lock): the header's E-STOP is the first Tab stop, Esc
    presses it, a click presses it, and the audit says an anonymous page of this origin did it."""
    context = browser.new_context()
    try:
        page = context.new_page()
        page.goto(machine.url + "/")
        page.get_by_label("Write token").wait_for()
        page.keyboard.press("Tab")  # the first Tab stop of a freshly loaded page
        assert page.evaluate("document.activeElement.id") == "estop"
        for press in ("Escape", "click"):
            since = machine.get("/api/events", params={"limit": 10000}).json()[-1]["id"]
            _move_running(machine)
            page.evaluate("document.activeElement.blur()")
            if press == "Escape":
                page.keyboard.press("Escape")
            else:
                page.get_by_role("button", name="E-STOP").click()
            wait_for(lambda: machine.get("/api/state").json()["state"] == "estop", 3.0)
            events = machine.get("/api/events", params={"since_id": since, "limit": 1000}).json()
            stop = next(e for e in events if e["message"] == "estop")
            assert stop["actor"].startswith("anonymous") and machine.url in stop["actor"], (press, stop["actor"])
            assert machine.post("/api/reset").status_code == 200
    finally:
        context.close()


def test_esc_inside_the_console_frame_presses_estop(machine: Server, open_console: Any) -> None:
    page = open_console()
    frame = console_frame(page)
    frame.get_by_role("button", name="Enable").wait_for()
    _move_running(machine)
    frame.locator("body").click(position={"x": 5, "y": 5})  # focus inside the viser frame
    page.keyboard.press("Escape")
    wait_for(lambda: machine.get("/api/state").json()["state"] == "estop", 3.0)
    last = machine.get("/api/events", params={"limit": 10000}).json()
    assert any(e["message"] == "estop" and e["actor"] == "console" for e in last[-20:])


def test_the_api_docs_work_offline(machine: Server, browser: Any) -> None:
    """/docs loads Swagger UI from this server alone, under its strict policy: with every other
    host unreachable the operations render, and nothing breaks the policy."""
    context = browser.new_context()
    foreign: list[str] = []
    violations: list[str] = []
    own = machine.url

    def only_ours(route: Any) -> None:
        if route.request.url.startswith(own) or route.request.url.startswith("data:"):
            route.continue_()
        else:
            foreign.append(route.request.url)
            route.abort()

    try:
        context.route("**/*", only_ours)
        page = context.new_page()
        page.on("console", lambda msg: violations.append(msg.text) if "Content Security Policy" in msg.text else None)
        page.goto(own + "/docs")
        page.locator(".opblock-summary-path", has_text="/api/state").first.wait_for(timeout=20_000)
        assert page.locator(".opblock").count() > 20
        assert foreign == [] and violations == [], (foreign, violations)
    finally:
        context.close()


def test_a_fault_is_announced_on_every_open_console(machine: Server, open_console: Any) -> None:
    first, second = open_console(), open_console()
    assert machine.post("/api/enable").status_code == 200
    assert machine.post("/api/sim/faults", {"kind": "drive_fault", "axis": 1}).status_code == 200
    wait_for(lambda: machine.get("/api/state").json()["state"] == "fault", 2.0)
    for page in (first, second):
        console_frame(page).get_by_text("FAULT: drive_fault", exact=False).first.wait_for(timeout=10_000)
        badge = console_frame(page).locator("[data-testid=state-badge]")
        wait_for(lambda b=badge: b.get_attribute("data-state") == "fault", 5.0)


def test_identify_from_the_console_shows_results_and_applies_them(machine: Server, open_console: Any) -> None:
    """Last in this file: it leaves the adaptive controllers with the identified estimates."""
    page = open_console()
    frame = console_frame(page)
    frame.get_by_role("button", name="Enable").click()
    wait_for(lambda: machine.get("/api/state").json()["state"] == "enabled", 5.0)
    identify = frame.get_by_role("button", name="Identify", exact=True)
    if not identify.is_visible():
        frame.get_by_text("Identification", exact=True).click()  # the folder starts collapsed
    frame.get_by_label("strokes").click()
    frame.get_by_role("option", name="2", exact=True).click()
    identify.click()
    wait_for(lambda: machine.get("/api/state").json()["state"] == "moving", 10.0)
    runs = machine.get("/api/runs", params={"kind": "identify"}).json()
    session = runs[0]["id"]
    frame.get_by_text(f"Session {session}: exciting", exact=False).first.wait_for(timeout=15_000)
    wait_for(lambda: machine.get(f"/api/identify/{session}").json()["state"] == "done", 40.0, every_s=0.2)
    result = machine.get(f"/api/identify/{session}").json()["result"]
    # The table shows the fitted θ1 of axis 0 in mV·s²/mm, as the server computed it.
    frame.get_by_text(f"{1e3 * result['axes'][0]['theta1_v_s2_mm']:.4g}±", exact=False).first.wait_for(timeout=10_000)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console-identify.png"))
    before = machine.get("/api/gains", params={"controller": "arc"}).json()["gains"]["theta0"]
    frame.get_by_role("button", name="Apply identified values").click()
    wait_for(lambda: machine.get("/api/gains", params={"controller": "arc"}).json()["gains"]["theta0"] != before, 10.0)
    theta0 = machine.get("/api/gains", params={"controller": "arc"}).json()["gains"]["theta0"]
    assert theta0[1][0] == pytest.approx(result["axes"][1]["theta1_v_s2_mm"])
    frame.get_by_text("saved as", exact=False).first.wait_for(timeout=10_000)
    assert list(machine.config.parent.glob("*.identified-*.yaml"))
    events = machine.get("/api/events", params={"kind": "write", "limit": 10000}).json()
    assert any(e["actor"] == "console" and e["message"] == f"apply identification {session}" for e in events)
