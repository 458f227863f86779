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

// The console's connection, as viser's own client sees it. viser talks to its server from a Web
// Worker, which tells the page "connected" and "closed" (and reconnects by itself after a close).
// Listening beside viser's own handler, this page says over the whole landing page when the
// connection is down (and in its own document when it is not framed), and gives the socket this
// tab's id (?arcsyncTab=, kept in sessionStorage, so it survives the reconnect and a reload):
// the server keeps what an operator typed under that id and puts it back into the controls it
// builds for the reconnected socket. viser retries a closed socket only while its document has
// the focus (every second); a console nobody has clicked into (a watcher's wall display, the
// frame beside the header the operator last used) stayed disconnected for good, so this page
// asks the worker to retry at the same pace whenever viser would not.
(() => {
  const RETRY_MS = 1000;
  const TAB_KEY = "arcsyncTab";
  let tab = sessionStorage.getItem(TAB_KEY);
  if (!tab || !/^[0-9a-f]{32}$/.test(tab)) {
    const bytes = crypto.getRandomValues(new Uint8Array(16));
    tab = Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
    sessionStorage.setItem(TAB_KEY, tab);
  }
  const framed = window.parent !== window;
  let overlay = null;
  function showHere(connected) {
    if (framed) return;  // the landing page draws its own, over everything but its E-STOP
    if (!overlay && document.body) {
      overlay = document.createElement("div");
      overlay.id = "arcsync-disconnected";
      overlay.setAttribute("role", "alert");
      overlay.textContent = "Disconnected — reconnecting…";
      overlay.style.cssText = "position:fixed;inset:0;z-index:2147483647;display:none;align-items:center;" +
        "justify-content:center;background:rgba(15,23,42,0.6);color:#fff;font:600 28px system-ui,sans-serif";
      document.body.appendChild(overlay);
    }
    if (overlay) overlay.style.display = connected ? "none" : "flex";
  }
  function report(connected) {
    document.documentElement.dataset.arcsyncConnection = connected ? "connected" : "disconnected";
    showHere(connected);
    if (framed) window.parent.postMessage({ arcsyncConsole: connected ? "connected" : "disconnected" }, location.origin);
  }
  const NativeWorker = window.Worker;
  window.Worker = class extends NativeWorker {
    constructor(url, options) {
      super(url, options);
      let retrying = null;
      this.addEventListener("message", (event) => {
        const type = event.data && event.data.type;
        if (type !== "connected" && type !== "closed") return;
        const connected = type === "connected";
        report(connected);
        if (connected && retrying !== null) {
          clearInterval(retrying);
          retrying = null;
        } else if (!connected && retrying === null) {
          retrying = setInterval(() => {
            if (!document.hasFocus()) super.postMessage({ type: "retry" });
          }, RETRY_MS);
        }
      });
    }
    postMessage(data, transfer) {
      if (data && data.type === "set_server" && typeof data.server === "string") {
        const url = new URL(data.server, location.href);
        url.searchParams.set(TAB_KEY, tab);
        data = Object.assign({}, data, { server: url.toString() });
      }
      return transfer === undefined ? super.postMessage(data) : super.postMessage(data, transfer);
    }
  };
})();
