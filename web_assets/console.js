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

function showConsole() {
  login.hidden = true;
  lock.hidden = false;
  frame.hidden = false;
  if (!frame.src) frame.src = "/viser/";
}

function showLogin(message) {
  frame.hidden = true;
  frame.removeAttribute("src");
  lock.hidden = true;
  login.hidden = false;
  loginError.textContent = message || "";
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
    showConsole();
  } else {
    const body = await r.json().catch(() => ({}));
    showLogin(typeof body.detail === "string" ? body.detail : `refused (${r.status})`);
  }
});

lock.addEventListener("click", async () => {
  await fetch("/api/session", { method: "DELETE", credentials: "same-origin" });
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
  } catch (err) {
    // A frame of another origin cannot be watched; ours is same-origin.
  }
});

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

connect();
session().then((ok) => (ok ? showConsole() : showLogin()));
