"""The console open in real Chromium, and what the browser sees of it, for the service benchmark.

Playwright drives Debian's ``/usr/bin/chromium`` (never a downloaded browser).  It counts the
messages the browser receives on viser's WebSocket (each is one batch of scene and GUI updates:
the scene's update rate as delivered; viser's client reads it in a worker, where a page script
cannot see it, so the count comes from the browser's own network events), and a script in the
page counts animation frames (the rate the page renders at).  The scene the operator sees
updates at the smaller of the two.  The plots' redraw rate is counted by sampling a strip of the first
uPlot canvas every 20 ms and counting the samples that changed.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-dev-shm-usage",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--force-device-scale-factor=0.75",
]
VIEWPORT = {"width": 1280, "height": 800}

FRAMES_JS = """
async (seconds) => {
  let frames = 0;
  const end = performance.now() + seconds * 1000;
  await new Promise((done) => {
    const tick = () => { frames += 1; if (performance.now() < end) requestAnimationFrame(tick); else done(); };
    requestAnimationFrame(tick);
  });
  return frames;
}
"""

PLOT_SAMPLER_JS = """
async (seconds) => {
  const canvas = document.querySelector(".u-wrap canvas");
  if (!canvas) return { plot_redraws: 0, plot_samples: 0 };
  const ctx = canvas.getContext("2d", { willReadFrequently: true });
  const x0 = Math.floor(canvas.width * 0.6), w = canvas.width - x0;
  const signature = () => {
    const d = ctx.getImageData(x0, 0, w, canvas.height).data;
    let h = 0;
    for (let i = 0; i < d.length; i += 16) h = (h * 31 + d[i] + d[i + 1] * 7 + d[i + 2] * 13) | 0;
    return h;
  };
  let last = signature(), changes = 0, samples = 0;
  const end = performance.now() + seconds * 1000;
  while (performance.now() < end) {
    await new Promise((r) => setTimeout(r, 20));
    const s = signature();
    samples += 1;
    if (s !== last) { changes += 1; last = s; }
  }
  return { plot_redraws: changes, plot_samples: samples };
}
"""

PLOTS_LIVE_INIT_JS = """
// Added to a context before its pages load: in the console's frame (/viser/), notes on the
// frame's own clock (ms since its navigation began) when it loaded and when all four charts
// first showed live data: every uPlot canvas drawn, and each one drawn anew since it was first
// drawn (the charts' time axis moves with the loop, while a chart with no data yet, or with a
// dead socket's last data, stays as it is).  Looked at every 20 ms.
if (location.pathname.startsWith("/viser")) {
  window.arcsyncPlots = { load_ms: null, drawn_ms: null, live_ms: null };
  addEventListener("load", () => { window.arcsyncPlots.load_ms = performance.now(); });
  let first = null;
  const look = setInterval(() => {
    const canvases = document.querySelectorAll(".uplot canvas");
    const signatures = [];
    for (const canvas of canvases) {
      if (!canvas.width || !canvas.height) return;
      const data = canvas.getContext("2d").getImageData(0, 0, canvas.width, canvas.height).data;
      let h = 0;
      for (let i = 0; i < data.length; i += 16) h = (h * 31 + data[i] + data[i + 1] * 7 + data[i + 2] * 13) | 0;
      signatures.push(h);
    }
    if (signatures.length !== 4) return;
    if (first === null) {
      first = signatures;
      window.arcsyncPlots.drawn_ms = performance.now();
      first.changed = [false, false, false, false];
    }
    signatures.forEach((h, i) => { if (h !== first[i]) first.changed[i] = true; });
    if (first.changed.every(Boolean)) {
      window.arcsyncPlots.live_ms = performance.now();
      clearInterval(look);
    }
  }, 20);
}
"""
"""An init script (``BrowserContext.add_init_script``): ``window.arcsyncPlots`` in the console's
frame says when it loaded and when its plots first drew live data (:func:`plots_live`)."""


def plots_live(frame_window: dict[str, Any] | None) -> float | None:
    """From the frame's ``window.arcsyncPlots``: ms from its load event to live plots; None if not yet."""
    if not frame_window or frame_window.get("live_ms") is None or frame_window.get("load_ms") is None:
        return None
    return float(frame_window["live_ms"]) - float(frame_window["load_ms"])


class ConsoleBrowser:
    """Chromium with the console unlocked; :meth:`measure` reports the rates the browser sees."""

    def __init__(self) -> None:
        self._pw: Any = None
        self._browser: Any = None
        self._context: Any = None
        self.page: Any = None
        self.viser_messages = 0

    async def start(self) -> None:
        from playwright.async_api import async_playwright  # dev dependency: only the benchmark needs it

        if not CHROMIUM.exists():
            raise RuntimeError(f"{CHROMIUM} is missing: scripts/ensure-chromium.sh installs Debian's chromium")
        self._pw = await async_playwright().start()
        self._browser = await self._pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)

    async def open(self, base: str, token: str) -> None:
        """A fresh page with the token given and the console shown (its scene and plots live)."""
        self._context = await self._browser.new_context(viewport=VIEWPORT)
        self.page = await self._context.new_page()

        def on_socket(ws: Any) -> None:
            # The console's socket, with or without its ?arcsyncTab= (web_assets/viser-page.js).
            if urlsplit(ws.url).path == "/viser":
                ws.on("framereceived", lambda _payload: self._count_message())

        self.page.on("websocket", on_socket)
        await self.page.goto(base + "/")
        await self.page.get_by_label("Write token").fill(token)
        await self.page.get_by_role("button", name="Unlock console").click()
        frame = self.page.frame_locator("#viser")
        await frame.get_by_role("button", name="E-STOP").wait_for(timeout=60_000)
        await frame.locator(".u-wrap canvas").first.wait_for(timeout=60_000)

    def _count_message(self) -> None:
        self.viser_messages += 1

    def _frame(self) -> Any:
        for frame in self.page.frames:
            if "/viser" in frame.url:
                return frame
        raise RuntimeError("console: the viser frame is not loaded")

    async def measure(self, seconds: float) -> dict[str, float]:
        """Over ``seconds``: viser messages/s arriving, animation frames/s, plot redraws/s."""
        frame = self._frame()
        messages_before = self.viser_messages
        t0 = asyncio.get_running_loop().time()
        frames, plot = await asyncio.gather(
            frame.evaluate(FRAMES_JS, seconds), frame.evaluate(PLOT_SAMPLER_JS, seconds)
        )
        elapsed = asyncio.get_running_loop().time() - t0
        messages_hz = (self.viser_messages - messages_before) / elapsed
        frames_hz = frames / elapsed
        return {
            "viser_messages_hz": messages_hz,
            "render_fps": frames_hz,
            "scene_hz": min(messages_hz, frames_hz),
            "plot_redraw_hz": plot["plot_redraws"] / elapsed,
        }

    async def close_page(self) -> None:
        if self._context is not None:
            await self._context.close()
            self._context = self.page = None

    async def stop(self) -> None:
        await self.close_page()
        if self._browser is not None:
            await self._browser.close()
        if self._pw is not None:
            await self._pw.stop()
