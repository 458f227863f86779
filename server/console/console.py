"""The operator console: a viser server in the API process, its scene, plots and controls, and the
publisher thread that keeps them live.

The loop never touches viser.  One publisher thread reads the telemetry ring (shared memory) at
``scene_hz`` and assigns the scene inside ``server.atomic()`` (one message batch per update);
every ``1/plot_hz`` it also redraws the plots from the last ``plot_window_s`` of rows, and once
a second the run list, the fault history and the loop figures.  Loop events (trips, e-stop)
reach it through the recorder's listener as a queue, and become a notification on every
connected client, removed again when the machine is reset.

Each browser that holds the token gets its own controls (:class:`server.console.panel.Panel`,
in viser's per-client GUI); a watcher gets none.  The scene, plots, state and runs are one
shared copy (:mod:`server.console.shared`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from typing import Any

import numpy as np

from server.config import ConsoleConfig
from server.console import shared
from server.console.capture_chart import CaptureChart, capture_chart
from server.console.door import OPERATOR, client_role, client_tab, start_viser
from server.console.drafts import DraftBook, Form, RecordingGui
from server.console.panel import Panel
from server.console.plots import PLOT_COLUMNS, LivePlots
from server.console.programs_view import CAPTURE_ROWS, PROGRAM_ROWS, ProgramsView
from server.console.scene import Scene
from server.machine.safety import safety_limits
from server.machine.trace import COL, row_vector
from server.service.errors import ServiceError
from server.service.recorder import state_of
from server.service.service import Service
from server.service.storage_schema import NotFound

log = logging.getLogger("arcsync.console")

READOUT_HZ = 5.0
"""The readout labels' text (and the freshness line) is rewritten this often [Hz]: enough to read,
and text is costly to lay out; the landing page calls the console stale after 1 s without one."""
IDLE_PERIOD_S = 0.5
"""With no browser connected the publisher only checks this often whether one has come [s]."""
SLOW_REFRESH_S = 1.0
"""Run list, fault history, loop figures and the estimate boxes are refreshed this often [s]."""
HEALTH_WINDOW_S = 10.0
"""The loop-health alarm counts late periods over this window [s]."""
ARMED = ("enabled", "moving")
LATCHED = ("fault", "estop")
WATCHER_NOTE = (
    "**Watching** (read-only): no control acts from here. Give the write token above to operate; "
    "the header's E-STOP works for everyone."
)


class Console:
    """Owns the viser server (127.0.0.1, behind the door) and the publisher; started and stopped by the lifespan."""

    def __init__(self, svc: Service, cfg: ConsoleConfig) -> None:
        self.svc = svc
        self.cfg = cfg
        self.limits = safety_limits(svc.cfg)
        # Loopback only, whatever the API binds, and behind the door: viser checks neither Origin
        # nor Host, so its listener refuses every handshake without the secret the relay at /viser
        # (behind the session cookie) sends (server.console.door).
        self.server, self.upstream = start_viser("127.0.0.1", cfg.viser_port, label="arcsync", verbose=False)
        self.port: int = self.upstream.port
        self.server.gui.configure_theme(control_width="large", show_share_button=False, show_logo=False)
        self.scene = Scene(self.server, self.limits.soft_min_mm, self.limits.soft_max_mm, cfg.stage_spacing_mm)
        self.plot_panel = self.server.gui.add_panel()
        with self.plot_panel.add_tab("Live plots") as self.plot_tab:
            self.plot_status = self.server.gui.add_markdown("")
            self.plots = LivePlots(self.server.gui, cfg.plot_window_s, cfg.plot_points)
        self.plot_panel.dock_left()
        self.plot_panel.set_width(460)
        gui = self.server.gui
        order = shared.ORDER
        self.badge = gui.add_html(
            shared.state_badge_html("disabled", None, svc.cfg.loop.controller), order=order["badge"]
        )
        self.freshness = gui.add_html(shared.freshness_html(shared.wall_time_s(), 0), order=order["freshness"])
        self.health = gui.add_html(shared.health_html(""), order=order["health"])
        self.who = gui.add_markdown("", order=order["who"])
        with gui.add_folder("Runs", order=order["runs"]):
            self.runs = gui.add_markdown("No runs yet.")
        with gui.add_folder("Fault history", expand_by_default=False, order=order["faults"]):
            self.faults = gui.add_markdown("No trips.")
        with gui.add_folder("Loop", expand_by_default=False, order=order["loop"]):
            self.loop_md = gui.add_markdown("")
        self.programs = ProgramsView(gui, order["programs"], order["captures"], self._capture_chart)
        self._newest_program: tuple[Any, ...] | None = None
        # Per client: an operator's panel, or a watcher's note; and its notifications of trips.
        self._clients_lock = threading.Lock()
        self._roles: dict[int, str] = {}
        self._panels: dict[int, Panel] = {}
        self._alerts: dict[int, list[Any]] = {}
        # An operator's typed fields by client, kept by tab when its socket closes (server.console.drafts).
        self._forms: dict[int, tuple[str, Form]] = {}
        self._drafts = DraftBook()
        self.server.on_client_connect(self._connected)
        self.server.on_client_disconnect(self._disconnected)
        self._events: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        svc.recorder.add_listener(self._events.put)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, name="arcsync-console", daemon=True)
        self._box: tuple[np.ndarray, np.ndarray] | None = None
        self._badge_key: tuple[Any, ...] | None = None
        self._runs_key: tuple[Any, ...] | None = None
        self._gains_key: tuple[Any, ...] | None = None
        self._late: list[tuple[float, int]] = []
        self._last_tick = -1
        self._plotted_s = float("nan")
        self._plot_count = 0
        self._plot_status_at = -math.inf

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        with contextlib.suppress(Exception):
            self.server.stop()

    # ---- clients --------------------------------------------------------------------
    def _connected(self, client: Any) -> None:
        role = client_role(self.server, client.client_id)
        tab = client_tab(self.server, client.client_id)
        panel = None
        try:
            if role == OPERATOR:
                recording = RecordingGui(client.gui)
                panel = Panel(recording, client, self.svc, self.cfg, self.gains_applied)
                with self.plot_tab:  # an operator's own checkbox in the shared tab (a watcher has none)
                    panel.add_freeze(client.gui)
                form = Form(recording.inputs)
                if tab is not None:
                    # The same tab's socket again (viser reconnected it): what was typed comes back.
                    form.fill(self._drafts.take(tab))
                    with self._clients_lock:
                        self._forms[client.client_id] = (tab, form)
            else:
                client.gui.add_markdown(WATCHER_NOTE, order=10.0)
        except Exception:  # a client that left while its panel was built
            log.exception("console: building client %s's panel failed", client.client_id)
        with self._clients_lock:
            self._roles[client.client_id] = role
            if panel is not None:
                self._panels[client.client_id] = panel
            self._alerts[client.client_id] = []
            roles = dict(self._roles)
        self.who.content = shared.who_markdown(roles)

    def _disconnected(self, client: Any) -> None:
        with self._clients_lock:
            self._roles.pop(client.client_id, None)
            self._panels.pop(client.client_id, None)
            self._alerts.pop(client.client_id, None)
            kept = self._forms.pop(client.client_id, None)
            roles = dict(self._roles)
        if kept is not None:
            tab, form = kept
            self._drafts.keep(tab, form.typed())
        self.who.content = shared.who_markdown(roles)

    def panels(self) -> list[Panel]:
        with self._clients_lock:
            return list(self._panels.values())

    def gains_applied(self) -> None:
        """Gains or the controller changed (from any console): every operator's fields show what is in force."""
        for panel in self.panels():
            with contextlib.suppress(Exception):
                panel.load_gains()
        with contextlib.suppress(ServiceError):
            current = self.svc.gains()
            self._gains_key = (current["controller"], current.get("applied_tick"))

    # ---- the publisher ------------------------------------------------------------
    def _publish(self) -> None:
        period = 1.0 / self.cfg.scene_hz
        # The plots redraw every n-th scene frame, counted, not timed: timed against the frames'
        # own clock, a plot due at "now + 1/plot_hz" fell a few hundred µs after the frame that
        # should draw it about half the time and waited for the next one (15 Hz asked, ~10 Hz
        # published, 7.5/s seen by the browser).
        frames_per_plot = max(1, round(self.cfg.scene_hz / self.cfg.plot_hz))
        frame_count = 0
        next_slow = next_readout = time.monotonic()
        next_frame = time.monotonic()
        while not self._stop.is_set():
            if not self.server.get_clients():
                # Nobody is watching: drawing would only cost the API process CPU (and the GIL).
                self._drain_events()
                self._badge_key = None  # redraw the badge for whoever connects next
                self._stop.wait(IDLE_PERIOD_S)
                next_frame = next_slow = next_readout = time.monotonic()
                frame_count = 0
                continue
            try:
                now = time.monotonic()
                self._notify()
                readouts = now >= next_readout
                if readouts:
                    next_readout = now + 1.0 / READOUT_HZ
                with self.server.atomic():
                    self._update_scene(readouts)
                    if frame_count % frames_per_plot == 0:
                        self._update_plots()
                frame_count += 1
                if now >= next_slow:
                    next_slow = now + SLOW_REFRESH_S
                    self._update_slow(now)
            except Exception:  # the console must outlive any one bad frame
                log.exception("console: publishing a frame failed")
            next_frame += period
            delay = next_frame - time.monotonic()
            if delay < 0:
                next_frame = time.monotonic()  # behind: skip frames rather than burst
                delay = 0.0
            self._stop.wait(delay)

    def _drain_events(self) -> None:
        """Drop queued events: a console that connects later reads the state from the badge."""
        while True:
            try:
                self._events.get_nowait()
            except queue.Empty:
                return

    def _update_scene(self, readouts: bool = True) -> None:
        rows = self.svc.loop.ring.latest(1)
        if not len(rows):
            return
        row = rows[-1]
        state = state_of(row)
        velocity = np.nan_to_num(row_vector(row, "velocity_mm_s"))
        tracking = row_vector(row, "tracking_error_mm")
        share = np.abs(tracking) / self.limits.following_limit_mm(velocity)
        self.scene.update(
            row_vector(row, "measured_mm"),
            row_vector(row, "desired_mm"),
            tracking,
            row_vector(row, "sync_error_mm"),
            share,
            state in ARMED,
            readouts,
        )
        tick = int(row[COL["tick"]])
        if readouts and tick != self._last_tick:
            # Only new loop data counts as an update: a console showing a loop that stopped is stale too.
            self._last_tick = tick
            self.freshness.content = shared.freshness_html(shared.wall_time_s(), tick)
        status = self.svc.machine_status()
        key = (state, repr(status.get("fault")), status.get("controller"))
        if key != self._badge_key:
            if self._badge_key is not None and self._badge_key[0] in LATCHED and state not in LATCHED:
                self._clear_alerts()  # reset: the trip's notifications go with it
            self._badge_key = key
            self.badge.content = shared.state_badge_html(state, status.get("fault"), str(status.get("controller")))

    def _update_plots(self) -> None:
        if any(panel.freeze_plots for panel in self.panels()):
            return
        n = int(self.cfg.plot_window_s / self.svc.dt_s)
        rows = self.svc.loop.ring.latest(n, columns=PLOT_COLUMNS)
        if len(rows) < 2:
            return
        newest_s = float(rows[-1, 0])
        if newest_s == self._plotted_s:
            return  # no new loop data (a loop that stopped): the charts would be drawn unchanged
        self._plotted_s = newest_s
        self._plot_count += 1
        lo, hi = self._box if self._box is not None else (None, None)
        self.plots.update(rows, lo, hi, estimates=self._plot_count % 2 == 1)
        now = time.monotonic()
        if now - self._plot_status_at >= 1.0 / READOUT_HZ:
            # Text the browser lays out again (markdown, too): at the readouts' rate, not the plots'.
            self._plot_status_at = now
            self.plot_status.content = f"last {self.cfg.plot_window_s:g} s, to t = {rows[-1, 0]:.2f} s"

    def _update_slow(self, now: float) -> None:
        try:
            gains = self.svc.gains()
        except ServiceError:
            gains = None
        if gains is not None and "theta_min" in gains["gains"]:
            self._box = (np.asarray(gains["gains"]["theta_min"]), np.asarray(gains["gains"]["theta_max"]))
        elif gains is not None:
            self._box = None
        if gains is not None and (gains["controller"], gains.get("applied_tick")) != self._gains_key:
            self.gains_applied()  # changed over REST, or by the identification: show it everywhere
        runs = self.svc.storage.list_runs(limit=shared.RUN_ROWS)
        key = tuple((r["id"], r["state"]) for r in runs)
        if key != self._runs_key:
            self._runs_key = key
            self.runs.content = shared.runs_markdown(runs)
            self.faults.content = shared.faults_markdown(
                self.svc.storage.list_runs(limit=shared.FAULT_ROWS, kind="trip")
            )
        self._update_programs()
        stats = self.svc.loop_stats()
        self.loop_md.content = self._loop_text(stats)
        self.health.content = shared.health_html(self._health(now, stats))
        wall = shared.wall_time_s()
        for panel in self.panels():
            with contextlib.suppress(Exception):
                panel.refresh(wall)

    def _update_programs(self) -> None:
        """Programs and captures (shared); the newest program read whole only when it gained a cycle."""
        programs = self.svc.programs.recent(PROGRAM_ROWS)
        newest = None
        if programs:
            key = (programs[0]["id"], programs[0].get("cycles_done"))
            if key != self._newest_program:
                self._newest_program = key
                with contextlib.suppress(ServiceError):
                    newest = self.svc.programs.get(int(programs[0]["id"]))
        captures = self.svc.storage.list_runs(limit=CAPTURE_ROWS, kind="capture")
        self.programs.refresh(programs, newest, captures)

    def _capture_chart(self, capture: dict[str, Any]) -> CaptureChart | None:
        """A finished capture's chart, from its rows in the store (read by the Captures view only
        when the newest capture changes)."""
        try:
            columns, rows = self.svc.storage.trace(int(capture["id"]))
        except NotFound:
            return None  # deleted since it was listed (retention): the next list has no such capture
        return capture_chart(capture, columns, rows)

    def _loop_text(self, stats: dict[str, Any]) -> str:
        text = shared.loop_text(stats)
        if self.svc.cfg.hal.kind == "canopen":
            text += "\n\n" + shared.bus_markdown(self.svc.bus_stats(self.svc.machine_status()))
        return text

    def _health(self, now: float, stats: dict[str, Any]) -> str:
        """The loop-health alarm over the last :data:`HEALTH_WINDOW_S` of late-period counts."""
        self._late.append((now, int(stats["late_periods"])))
        while len(self._late) > 1 and now - self._late[1][0] >= HEALTH_WINDOW_S:
            self._late.pop(0)
        then, late_before = self._late[0]
        periods = int((now - then) / self.svc.dt_s)
        return shared.health_alarm(stats, late_before if periods > 0 else None, periods, self.svc.dt_s)

    def _notify(self) -> None:
        """Trips and e-stops become a notification on every connected client (kept until a reset)."""
        while True:
            try:
                event = self._events.get_nowait()
            except queue.Empty:
                return
            title = body = None
            if event.get("type") == "trip":
                title, body = f"FAULT: {event.get('code')}", str(event.get("message", ""))
            elif event.get("type") == "state" and event.get("to") == "estop":
                title, body = "E-STOP", "All axes stopped. Reset, then enable, to re-arm."
            if title is None:
                continue
            clients = self.server.get_clients()
            for client_id, client in clients.items():
                with contextlib.suppress(Exception):
                    handle = client.add_notification(title, body or "", color="red", with_close_button=True)
                    with self._clients_lock:
                        self._alerts.setdefault(client_id, []).append(handle)

    def _clear_alerts(self) -> None:
        """Remove every trip and e-stop notification: the machine was reset, they are history now
        (the fault history keeps them)."""
        with self._clients_lock:
            handles = [h for hs in self._alerts.values() for h in hs]
            for hs in self._alerts.values():
                hs.clear()
        for handle in handles:
            with contextlib.suppress(Exception):
                handle.remove()
