// The landing page: the header (state, connection, positions, E-STOP), the token prompt, and the
// viser console in a frame once this browser holds the token. No framework and no network
// beyond this server: it must work on a machine with no internet at all.
"use strict";

const stateBadge = document.getElementById("state");
const connection = document.getElementById("connection");
const positions = document.getElementById("positions");
const login = document.getElementById("login");
const loginError = document.getElementById("login-error");
const frame = document.getElementById("viser");
const lock = document.getElementById("lock");

// Writes from this page carry the session cookie and this header; no other site can add it.
const CONSOLE_HEADERS = { "X-Arcsync-Console": "1" };

async function session() {
  const r = await fetch("/api/session", { credentials: "same-origin" });
  return r.ok && (await r.json()).authenticated;
}

// The console shows for everyone: with the token as an operator's, without it read-only (the
// relay decides which by the cookie its WebSocket brings, so the frame is reloaded on a change).
function loadFrame() {
  frame.hidden = false;
  frame.src = softwareGl() ? `/viser/?fixedDpr=${SOFTWARE_GL_DPR}&arcsyncSoftwareGl=1` : "/viser/";
}

// Without a GPU (SwiftShader, llvmpipe: WebGL drawn by the CPU) the cost of a frame is its pixels:
// measured in headless Chromium on the 2-core test host, the console drew 14 frames/s at
// 1280x800 and 55 at 640x400. There the frame is drawn at SOFTWARE_GL_DPR of the device's pixel
// ratio (viser's own fixedDpr setting; the browser scales it up), which a screen without a GPU
// pays for in sharpness only; and its 3D view is drawn without antialiasing (viser-page.js).
const SOFTWARE_GL_DPR = 0.5;
const SOFTWARE_RENDERERS = /swiftshader|llvmpipe|softpipe|software|microsoft basic render/i;
let softwareGlSeen = null;
function softwareGl() {
  if (softwareGlSeen !== null) return softwareGlSeen;
  softwareGlSeen = false;
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    if (gl) {
      const info = gl.getExtension("WEBGL_debug_renderer_info");
      const renderer = info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
      softwareGlSeen = SOFTWARE_RENDERERS.test(String(renderer));
      const lose = gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();  // one probe context, given back at once
    }
  } catch (err) {
    softwareGlSeen = false;
  }
  return softwareGlSeen;
}

function showConsole() {
  login.hidden = true;
  lock.hidden = false;
  loadFrame();
}

function showLogin(message) {
  lock.hidden = true;
  login.hidden = false;
  loginError.textContent = message || "";
  loadFrame();
  // No autofocus on the token field: the first Tab stop of every page is the E-STOP.
}

document.getElementById("login-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const token = document.getElementById("token").value;
  const r = await fetch("/api/session", {
    method: "POST", credentials: "same-origin",
    headers: { "Content-Type": "application/json" }, body: JSON.stringify({ token }),
  });
  if (r.status === 204) {
    document.getElementById("token").value = "";
    tellOtherTabs("unlocked");
    showConsole();
  } else {
    const body = await r.json().catch(() => ({}));
    // Refused: the read-only console stays as it is; only the message changes.
    loginError.textContent = typeof body.detail === "string" ? body.detail : `refused (${r.status})`;
  }
});

// Lock and unlock act on every tab of this browser: they share the cookie, but each tab's console
// keeps the role its WebSocket opened with until its frame reloads. So a tab that locks (or
// unlocks) tells the others, which reload their console at once: after a Lock, another tab can
// no longer press anything (its new socket comes without the cookie, as a watcher's).
const sessionChannel = "BroadcastChannel" in window ? new BroadcastChannel("arcsync-session") : null;
function tellOtherTabs(what) {
  if (sessionChannel) sessionChannel.postMessage(what);
}
if (sessionChannel) {
  sessionChannel.addEventListener("message", async (event) => {
    if (event.data === "locked") {
      showLogin("Locked in another tab of this browser: give the token to unlock.");
    } else if (event.data === "unlocked" && (await session())) {
      showConsole();
    }
  });
}

lock.addEventListener("click", async () => {
  await fetch("/api/session", { method: "DELETE", credentials: "same-origin" });
  tellOtherTabs("locked");
  showLogin("Locked: give the token to unlock.");
});

// E-STOP acts on press, like a mushroom button, not on release: a click would wait for the
// mouse to come up. Keyboard activation (Enter, Space) arrives as a click with detail 0. It needs
// no token: whoever sees the machine may stop it (a locked page too); the server audits who.
const estopStatus = document.getElementById("estop-status");
async function estop() {
  try {
    const r = await fetch("/api/estop", { method: "POST", credentials: "same-origin", headers: CONSOLE_HEADERS });
    estopStatus.textContent = r.ok ? "E-STOP sent" : `E-STOP refused (${r.status})`;
  } catch (err) {
    estopStatus.textContent = "E-STOP failed: the server does not answer";
  }
}
const estopButton = document.getElementById("estop");
estopButton.addEventListener("pointerdown", (event) => {
  if (event.button !== 0) return;
  estop();
  // When the press happened and when this page got to handle it (epoch ms): the browser's own
  // input delay, for the tests to tell apart from the server's.
  window.arcsyncLastEstop = { pressed_ms: performance.timeOrigin + event.timeStamp,
                              handled_ms: performance.timeOrigin + performance.now() };
});
estopButton.addEventListener("click", (event) => { if (event.detail === 0) estop(); });

// Esc presses E-STOP on every console page: this one, and the viser frame (same origin, so its
// keys can be watched from here once it has loaded).
function estopOnEscape(event) {
  if (event.key === "Escape" && !event.repeat) {
    event.preventDefault();
    estop();
    window.arcsyncLastEstop = { pressed_ms: performance.timeOrigin + event.timeStamp, key: "Escape" };
  }
}
document.addEventListener("keydown", estopOnEscape, true);
frame.addEventListener("load", () => {
  try {
    frame.contentWindow.addEventListener("keydown", estopOnEscape, true);
    watchLabels(frame.contentDocument);
  } catch (err) {
    // A frame of another origin cannot be watched; ours is same-origin.
  }
});

// viser's text inputs are drawn beside a <label for=uuid> that points at nothing (the input gets
// Mantine's own id), so neither a screen reader nor a click on the label finds the field. Name
// each such input after its label (aria-label, which the frame's React never writes), in
// passes at most every LABEL_PASS_MS while the panel changes.
const LABEL_PASS_MS = 250;
function labelInputs(doc) {
  for (const label of doc.querySelectorAll("label[for]")) {
    if (doc.getElementById(label.htmlFor)) continue;
    const row = label.closest(".mantine-Flex-root") || label.parentElement.parentElement.parentElement;
    const input = row && row.querySelector("input, textarea");
    if (input && input.getAttribute("aria-label") !== label.textContent) {
      input.setAttribute("aria-label", label.textContent);
    }
  }
}
function watchLabels(doc) {
  let pending = false;
  const observer = new MutationObserver(() => {
    if (pending) return;
    pending = true;
    setTimeout(() => { pending = false; labelInputs(doc); }, LABEL_PASS_MS);
  });
  observer.observe(doc.body, { childList: true, subtree: true });
  labelInputs(doc);
}

// Telemetry at 10 Hz for the header; reconnects by itself, and says when it is not connected.
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/telemetry/ws`);
  ws.onopen = () => {
    ws.send(JSON.stringify({ rate_hz: 10, fields: ["measured_mm"] }));
    connection.dataset.connected = "true";
    connection.textContent = "live";
  };
  ws.onmessage = (msg) => {
    const sample = JSON.parse(msg.data);
    if (!("tick" in sample)) return;
    stateBadge.dataset.state = sample.state;
    stateBadge.textContent = sample.state;
    positions.textContent = sample.measured_mm.map((x, i) => `x${i} ${Number(x).toFixed(3)}`).join("  ") + " mm";
  };
  ws.onclose = () => {
    connection.dataset.connected = "false";
    connection.textContent = "offline";
    setTimeout(connect, 1000);
  };
}

// Is the console below live? Its freshness line carries the server's time of its last update
// with new loop data (data-updated-ms); the page times how long since that last changed on its
// own clock (so the two clocks need not agree), and past STALE_MS says so in red. Only the
// page can tell: a server that stopped sending cannot say that it stopped.
const STALE_MS = 1000;
const FRESHNESS_POLL_MS = 200;
const freshness = document.getElementById("freshness");
let lastStamp = null;
let lastChangeMs = performance.now();
function checkFreshness() {
  let stamp = null;
  try {
    const line = frame.contentDocument && frame.contentDocument.querySelector("[data-testid=freshness]");
    stamp = line ? line.dataset.updatedMs : null;
  } catch (err) {
    stamp = null;
  }
  const now = performance.now();
  if (stamp !== null && stamp !== lastStamp) {
    lastStamp = stamp;
    lastChangeMs = now;
  }
  const age = now - lastChangeMs;
  if (stamp === null && lastStamp === null) {
    freshness.dataset.stale = "unknown";
    freshness.textContent = "console: connecting…";
  } else if (age > STALE_MS) {
    freshness.dataset.stale = "true";
    freshness.textContent = `STALE: console not updated for ${(age / 1000).toFixed(1)} s`;
  } else {
    freshness.dataset.stale = "false";
    const at = new Date(Number(lastStamp));
    freshness.textContent = `console live · ${at.toISOString().slice(11, 21)} UTC`;
  }
}
setInterval(checkFreshness, FRESHNESS_POLL_MS);
frame.addEventListener("load", () => { lastStamp = null; lastChangeMs = performance.now(); });

// The console's own connection (viser's socket, which viser reconnects by itself), as the frame
// reports it (viser-page.js): while it is down the whole page says so, above everything but the
// E-STOP, which works through the REST API whatever the console's socket does.
const disconnected = document.getElementById("disconnected");
window.addEventListener("message", (event) => {
  if (event.origin !== location.origin || event.source !== frame.contentWindow) return;
  const what = event.data && event.data.arcsyncConsole;
  if (what === "connected" || what === "disconnected") disconnected.hidden = what === "connected";
});
frame.addEventListener("load", () => { disconnected.hidden = true; });

connect();
session().then((ok) => (ok ? showConsole() : showLogin()));
