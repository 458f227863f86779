"""The console's tools in real Chromium against the real server: the script viser's page carries
(software GL without antialiasing), the header's E-STOP in view however the panel scrolls, the
queue with a Cancel per move, Save config, Lock across the tabs of a browser (in the page and at
the relay), the scope armed from the console, and the programs and captures every console
shows.  Effects are checked over REST.
"""

from __future__ import annotations

import time
from typing import Any

import httpx
import pytest

from tests.browser import console_frame, settle
from tests.e2e.test_console import browser, machine, open_console, server, wait_for
from tests.e2e.test_viser_door import OPEN_TIMEOUT_S, SUBPROTOCOL, _is_button, _read_until
from tests.service_harness import TOKEN, Server

__all__ = ["browser", "machine", "open_console", "server"]  # fixtures, shared with test_console


def test_viser_page_carries_the_consoles_own_script_first(server: Server) -> None:
    """The relay puts web_assets/viser-page.js first in viser's page, before viser's bundle runs
    (it must wrap the WebGL context's creation), and the file is served."""
    page = server.get("/viser/")
    assert page.status_code == 200
    assert page.text.index('<script src="/assets/viser-page.js"></script>') < page.text.index("<script data-p")
    script = server.get("/assets/viser-page.js")
    assert script.status_code == 200 and "antialias: false" in script.text


def test_estop_in_view_queue_cancel_save_config_and_lock_across_tabs(
    machine: Server, open_console: Any, browser: Any
) -> None:
    """One operator's console: software GL draws without antialiasing; the header's E-STOP stays in
    view however far the panel is scrolled; repeated Go clicks show as queued moves, each
    cancelled on its own; Save config writes a new file and names it.  Then Lock in one tab of a
    browser turns its other tab into a watcher's console too."""
    page = open_console()
    frame = console_frame(page)
    viser = next(f for f in page.frames if "/viser" in f.url)
    # The 3D view's context: software WebGL here, so made without antialiasing (viser-page.js).
    # (three.js marks its canvas with data-engine; asking another canvas would make it a context.)
    assert viser.evaluate(
        """() => [...document.querySelectorAll("canvas[data-engine]")]
                   .map((c) => c.getContext("webgl2").getContextAttributes().antialias)"""
    ) == [False]
    # Scrolled to the bottom of the panel (its own E-STOP gone with the scroll), the page header's
    # E-STOP, outside the frame, is still the element under its own centre.
    scrolled = viser.evaluate(
        """async () => {
             const b = [...document.querySelectorAll("button")].find((x) => x.textContent.trim() === "E-STOP");
             const view = b.closest(".mantine-ScrollArea-viewport");
             view.scrollTop = view.scrollHeight;
             await new Promise((r) => setTimeout(r, 300));
             const top = b.getBoundingClientRect().bottom <= view.getBoundingClientRect().top;
             return { scrolled: view.scrollTop, panel_estop_gone: top };
           }"""
    )
    assert scrolled["scrolled"] > 100 and scrolled["panel_estop_gone"], scrolled
    assert page.evaluate(
        """() => { const b = document.getElementById("estop"), r = b.getBoundingClientRect();
                   return b === document.elementFromPoint(r.x + r.width / 2, r.y + r.height / 2); }"""
    )
    viser.evaluate("() => document.querySelector('.mantine-ScrollArea-viewport').scrollTop = 0")

    # Three Go clicks of long moves: one runs, two wait, each with its own Cancel.
    frame.get_by_role("button", name="Enable").click()
    wait_for(lambda: machine.get("/api/state").json()["state"] == "enabled", 5.0)
    start = machine.get("/api/state").json()["positions_mm"]
    duration = frame.get_by_label("duration [s]", exact=True)
    duration.fill("20")
    for axis, field in enumerate(frame.get_by_label(f"target axis {a} [mm]", exact=True) for a in range(3)):
        field.fill(format(start[axis] + 20.0, ".3f"))
    go = frame.get_by_role("button", name="Go")
    message = frame.locator("[data-testid=message]")
    ids = []
    for _ in range(3):
        shown = message.inner_text()
        go.click()
        wait_for(lambda s=shown: message.inner_text() != s and "queued" in message.inner_text(), 10.0)
        ids.append(machine.get("/api/moves").json()[0]["id"])
    assert len(set(ids)) == 3
    if not frame.get_by_text("queued", exact=False).first.is_visible():
        frame.get_by_text("Queue", exact=True).click()
    for move_id in ids[1:]:
        frame.get_by_role("button", name=f"Cancel move {move_id} →").wait_for(timeout=10_000)
    frame.get_by_role("button", name=f"Cancel move {ids[1]} →").click()
    wait_for(lambda: machine.get(f"/api/moves/{ids[1]}").json()["state"] == "aborted", 5.0)
    assert machine.get(f"/api/moves/{ids[2]}").json()["state"] == "queued"
    frame.get_by_role("button", name=f"Cancel move {ids[1]} →").wait_for(state="detached", timeout=10_000)
    events = machine.get("/api/events", params={"kind": "write", "limit": 10000}).json()
    assert any(e["actor"] == "console" and e["message"] == f"cancel move {ids[1]}" for e in events)
    assert machine.post("/api/stop").status_code == 200  # the rest of the queue goes with the stop

    # Save config: a new file beside the config, named in the panel.
    name = f"console-{int(time.time())}.yaml"
    frame.get_by_label("save as (.yaml, blank: dated name)", exact=True).fill(name)
    frame.get_by_role("button", name="Save config").click()
    frame.get_by_text(f"Saved as {name}", exact=False).first.wait_for(timeout=10_000)
    assert (machine.config.parent / name).is_file()

    # A second tab of the same browser, then Lock in the first: the second can no longer act.
    other = page.context.new_page()
    other.goto(machine.url + "/")
    console_frame(other).get_by_role("button", name="Disable").wait_for(timeout=60_000)
    settle(other)
    page.locator("#lock").click()
    console_frame(other).get_by_text("no control acts from here", exact=False).wait_for(timeout=60_000)
    assert console_frame(other).get_by_role("button", name="Disable", exact=True).count() == 0
    assert other.get_by_text("Locked in another tab", exact=False).is_visible()


def test_lock_closes_every_operator_socket_of_that_browser_and_only_those(server: Server) -> None:
    """At the relay, whatever a page's script does: Lock (DELETE /api/session) in a browser closes
    that browser's open operator sockets (code 4401; its tabs reconnect as watchers), and leaves
    another browser's operator socket open."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect as ws_connect

    from server.console.browsers import BROWSER_COOKIE, LOCKED_CLOSE
    from server.console.session import COOKIE

    def browser_cookies() -> dict[str, str]:
        with httpx.Client(base_url=server.url) as client:
            assert client.post("/api/session", json={"token": TOKEN}).status_code == 204
            return {COOKIE: client.cookies[COOKIE], BROWSER_COOKIE: client.cookies[BROWSER_COOKIE]}

    mine, other = browser_cookies(), browser_cookies()
    assert mine[BROWSER_COOKIE] != other[BROWSER_COOKIE]
    url = server.url.replace("http://", "ws://") + "/viser"
    kw: dict[str, Any] = {"subprotocols": [SUBPROTOCOL], "origin": server.url, "open_timeout": OPEN_TIMEOUT_S}

    def header(cookies: dict[str, str]) -> dict[str, str]:
        return {"Cookie": "; ".join(f"{k}={v}" for k, v in cookies.items())}

    with (
        ws_connect(url, additional_headers=header(mine), **kw) as tab,
        ws_connect(url, additional_headers=header(other), **kw) as elsewhere,
    ):
        _read_until(tab, _is_button("Enable"))  # both are operators' consoles
        _read_until(elsewhere, _is_button("Enable"))
        with httpx.Client(base_url=server.url, cookies=mine) as client:
            assert client.delete("/api/session").status_code == 204
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                tab.recv(timeout=10.0)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == LOCKED_CLOSE
        elsewhere.ping().wait(5.0)  # the other browser's console is still open
        elsewhere.recv(timeout=10.0)


def test_scope_armed_from_the_console_and_programs_and_captures_shown_to_a_watcher(
    machine: Server, open_console: Any, browser: Any
) -> None:
    """An operator arms the scope on move start from the console; a two-cycle program runs (over
    REST); a watcher's console lists the program with its cycles, charts them, lists the capture
    with its CSV link and charts it with the trigger at t = 0, and has no control to arm or stop
    anything."""
    page = open_console()
    frame = console_frame(page)
    arm = frame.get_by_role("button", name="Arm scope", exact=True)
    if not arm.is_visible():
        frame.get_by_text("Scope", exact=True).click()  # the folder starts collapsed
    frame.get_by_label("trigger", exact=True).click()
    frame.get_by_role("option", name="move_start", exact=True).click()
    arm.click()
    wait_for(lambda: machine.get("/api/scope").json()["state"] == "armed", 10.0)
    assert machine.get("/api/scope").json()["settings"]["trigger"] == "move_start"
    events = machine.get("/api/events", params={"kind": "write", "limit": 10000}).json()
    assert any(e["actor"] == "console" and e["message"] == "arm scope" for e in events)

    assert machine.post("/api/enable").status_code == 200
    x = machine.get("/api/state").json()["positions_mm"]
    there = [round(v + 5.0, 3) for v in x]
    back = [round(v, 3) for v in x]
    body = {
        "name": "console-check",
        "cycles": 2,
        "segments": [
            {"kind": "move", "targets_mm": there, "duration_s": 0.5},
            {"kind": "move", "targets_mm": back, "duration_s": 0.5},
        ],
    }
    r = machine.post("/api/programs", body)
    assert r.status_code in (200, 201, 202), r.text
    program_id = r.json()["id"]
    wait_for(lambda: machine.get(f"/api/programs/{program_id}").json()["state"] == "done", 30.0, every_s=0.1)
    wait_for(lambda: len(machine.get("/api/captures").json()) > 0, 10.0)
    capture_id = machine.get("/api/captures").json()[0]["id"]

    context = browser.new_context()
    try:
        watcher = context.new_page()
        watcher.goto(machine.url + "/")
        watching = console_frame(watcher)
        watching.get_by_text("no control acts from here", exact=False).wait_for(timeout=60_000)
        watching.get_by_text("Programs", exact=True).click()
        watching.get_by_role("cell", name="2 / 2 (100 %)").wait_for(timeout=10_000)
        watching.get_by_text("max error per cycle", exact=False).first.wait_for(timeout=10_000)
        watching.get_by_text("Captures", exact=True).click()
        link = watching.locator(f"a[href='/api/captures/{capture_id}.csv']")
        link.wait_for(timeout=10_000)
        # The newest capture's chart: titled with its id and trigger, x from -50 ms (the panel's
        # default pre-trigger 0.05 s) through 0 (the trigger) to 200 ms, the mark and three axes.
        watching.get_by_text(f"capture {capture_id}: move_start at tick", exact=False).wait_for(timeout=10_000)
        frame_of_viser = next(f for f in watcher.frames if "/viser" in f.url)
        chart = frame_of_viser.evaluate(
            """(prefix) => {
                 const charts = Object.values(window.__viserTestpoints?.uplots ?? {}).map((u) => u.chart);
                 const c = charts.find((c) => (c.root.querySelector(".u-title")?.textContent ?? "").startsWith(prefix));
                 if (!c) return null;
                 const x = Array.from(c.data[0]);
                 return { series: c.series.length, first: x[0], last: x[x.length - 1],
                          zeros: x.filter((v) => v === 0).length, xLabel: c.axes[0].label };
               }""",
            f"capture {capture_id}:",
        )
        assert chart is not None
        assert chart["series"] == 5 and chart["zeros"] == 5, chart
        assert chart["first"] == pytest.approx(-50.0) and chart["last"] == pytest.approx(200.0), chart
        assert chart["xLabel"] == "t − t_trigger [ms]", chart
        for name in ("Arm scope", "Disarm scope", "Abort program", "Save config"):
            assert watching.get_by_role("button", name=name).count() == 0, name
    finally:
        context.close()
