// Runs inside viser's own page (/viser/), before viser's bundle: the relay puts this script first
// in the page's <head> (server/console/proxy.py). No framework, no network.
"use strict";

// Without a GPU (software WebGL: SwiftShader, llvmpipe), every pixel of every frame is drawn by the
// CPU, and multisampling draws each one four times. The landing page tells this page that it
// runs on software GL (?arcsyncSoftwareGl=1, beside viser's own ?fixedDpr); then the 3D view's
// context is made without antialiasing. Measured in headless Chromium on the 2-core test host
// while the stages move: the GPU process spent 14 ms per frame with it, 10 ms without.
(() => {
  const params = new URLSearchParams(location.search);
  if (params.get("arcsyncSoftwareGl") !== "1") return;
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (type, attributes) {
    if (type === "webgl2" || type === "webgl") {
      attributes = Object.assign({}, attributes || {}, { antialias: false });
    }
    return getContext.call(this, type, attributes);
  };
})();

// The operator's E-STOP stays in view however far the control panel is scrolled: its row is made
// sticky at the top of the panel's scroll area. Between the row and that scroll area viser's
// containers clip with overflow: hidden, which would make each of them the row's scroll box (and
// the row stick to nothing); overflow: clip clips the same without being one. Re-applied, at most
// every PIN_PASS_MS, while the panel's elements change (viser rebuilds them).
(() => {
  const PIN_PASS_MS = 250;
  function pinEstop() {
    const button = [...document.querySelectorAll("button")].find((b) => b.textContent.trim() === "E-STOP");
    const row = button && button.parentElement;
    const viewport = row && row.closest(".mantine-ScrollArea-viewport");
    if (!viewport || row.dataset.arcsyncPinned === "1") return;
    row.dataset.arcsyncPinned = "1";
    row.dataset.testid = "pinned-estop";
    Object.assign(row.style, {
      position: "sticky", top: "0", zIndex: "20",
      background: "var(--mantine-color-body, white)", paddingTop: "4px", paddingBottom: "4px",
    });
    for (let e = row.parentElement; e && e !== viewport; e = e.parentElement) {
      if (getComputedStyle(e).overflowY === "hidden") e.style.overflow = "clip";
    }
  }
  let pending = false;
  const observer = new MutationObserver(() => {
    if (pending) return;
    pending = true;
    setTimeout(() => { pending = false; pinEstop(); }, PIN_PASS_MS);
  });
  document.addEventListener("DOMContentLoaded", () => {
    observer.observe(document.body, { childList: true, subtree: true });
    pinEstop();
  });
})();
