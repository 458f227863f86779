"""Real Chromium for the console tests: Debian's /usr/bin/chromium driven by Playwright.

Playwright never downloads a browser here: ``executable_path`` points at the system one, which
``scripts/test.sh`` installs when it is missing.  Headless, with SwiftShader for WebGL.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import pytest
from playwright.sync_api import Browser, FrameLocator, Page, sync_playwright

from server.bench.browser import CHROMIUM, CHROMIUM_ARGS, VIEWPORT

__all__ = ["CHROMIUM", "console_frame", "launch", "open_operator", "settle", "unlock"]


@contextlib.contextmanager
def launch() -> Iterator[Browser]:
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


def _context(browser: Browser, url: str, **page_kw: Any) -> Any:
    """A fresh browser context (no cookie) that notes every request not made to ``url``."""
    context = browser.new_context(viewport=VIEWPORT, **page_kw)  # type: ignore[arg-type]
    # The console must work with no network: every request is noted (passively; intercepting
    # would hold each one until this thread next calls Playwright), so a test can assert that
    # nothing was asked of anyone but this server.
    context.offsite_requests = []  # type: ignore[attr-defined]

    def note(request: Any) -> None:
        if not (
            request.url.startswith(url)
            or request.url.startswith(url.replace("http", "ws", 1))
            or request.url.startswith(("data:", "blob:"))
        ):
            context.offsite_requests.append(request.url)  # type: ignore[attr-defined]

    context.on("request", note)
    return context


def _console_shown(page: Page) -> Page:
    """Wait until the unlocked console's controls are drawn and it renders steadily."""
    page.locator("#viser").wait_for(state="visible")
    console_frame(page).get_by_role("button", name="E-STOP").wait_for(timeout=60_000)
    settle(page)
    return page


def open_operator(browser: Browser, url: str, token: str, **page_kw: Any) -> Page:
    """A fresh context that already holds the session cookie: the landing page opens straight into
    the operator's console.  One viser page load instead of :func:`unlock`'s two (the read-only
    console, then the unlocked one): each costs seconds of shader compiling in software.  The
    cookie comes from ``POST /api/session`` sent through the context's own request API, whose
    cookie jar is the browser context's, so the page is an operator's exactly as after an unlock
    (the unlock strip itself is tested through :func:`unlock`)."""
    context = _context(browser, url, **page_kw)
    answer = context.request.post(url + "/api/session", data={"token": token})
    assert answer.status == 204, f"POST /api/session: {answer.status} {answer.text()}"
    page = context.new_page()
    page.goto(url + "/")
    return _console_shown(page)


def unlock(browser: Browser, url: str, token: str, **page_kw: Any) -> Page:
    """A fresh context (no cookie) with the landing page open and the token given in the strip:
    the read-only console, then the operator's."""
    page = _context(browser, url, **page_kw).new_page()
    page.goto(url + "/")
    # The read-only console loads first; let it settle (its first seconds compile shaders in
    # software and hold the page's main thread), or the unlock click waits behind them.
    page.locator("#viser").wait_for(state="visible")
    for _ in range(600):  # the frame's navigation to /viser/ starts once the page asked for its session
        if any("/viser" in frame.url for frame in page.frames):
            break
        page.wait_for_timeout(50)
    settle(page)
    page.get_by_label("Write token").fill(token)
    page.get_by_role("button", name="Unlock console").click()
    return _console_shown(page)


SETTLE_JS = """
async () => {
  // Resolve once five animation frames in a row each took under 150 ms (or after 30 s): the
  // first seconds of a viser page compile shaders, in software here, and hold the main thread.
  const end = performance.now() + 30000;
  let last = performance.now(), quick = 0;
  while (quick < 5 && performance.now() < end) {
    await new Promise((r) => requestAnimationFrame(r));
    const now = performance.now();
    quick = now - last < 150 ? quick + 1 : 0;
    last = now;
  }
  return quick >= 5;
}
"""


def settle(page: Page) -> None:
    """Wait until the console renders steadily, so that a test's clicks are not timed against its start-up."""
    for frame in page.frames:
        if "/viser" in frame.url:
            frame.evaluate(SETTLE_JS)


def console_frame(page: Page) -> FrameLocator:
    return page.frame_locator("#viser")


@contextlib.contextmanager
def launch_or_fail() -> Iterator[Browser]:
    """:func:`launch`, failing (never skipping) the test when Debian's chromium is missing: the
    browser tests are part of the suite, and scripts/test.sh installs it."""
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: scripts/test.sh installs Debian's chromium (scripts/ensure-chromium.sh)")
    with launch() as b:
        yield b
