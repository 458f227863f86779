"""Real Chromium for the console tests: Debian's /usr/bin/chromium driven by Playwright.

Playwright never downloads a browser here: ``executable_path`` points at the system one, which
``scripts/test.sh`` installs when it is missing.  Headless, with SwiftShader for WebGL.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from playwright.sync_api import Browser, FrameLocator, Page, sync_playwright

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1600, "height": 1000}


@contextlib.contextmanager
def launch() -> Iterator[Browser]:
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


def unlock(browser: Browser, url: str, token: str, **page_kw: Any) -> Page:
    """A fresh context (no cookie) with the landing page open and the token given: the console shows."""
    context = browser.new_context(viewport=VIEWPORT, **page_kw)  # type: ignore[arg-type]
    page = context.new_page()
    page.goto(url + "/")
    page.get_by_label("Write token").fill(token)
    page.get_by_role("button", name="Unlock console").click()
    page.locator("#viser").wait_for(state="visible")
    console_frame(page).get_by_role("button", name="E-STOP").wait_for(timeout=60_000)
    return page


def console_frame(page: Page) -> FrameLocator:
    return page.frame_locator("#viser")
