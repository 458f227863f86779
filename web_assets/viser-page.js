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
