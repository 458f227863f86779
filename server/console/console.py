"""The operator console: a viser server in the API process, its scene, plots and controls, and the
publisher thread that keeps them live.

The loop never touches viser.  One publisher thread reads the telemetry ring (shared memory) at
``scene_hz`` and assigns the scene inside ``server.atomic()`` (one message batch per update);
every ``1/plot_hz`` it also redraws the plots from the last ``plot_window_s`` of rows, and once
a second the run list and loop figures.  Loop events (trips, e-stop) reach it through the
recorder's listener as a queue, and become a notification on every connected client.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from typing import Any

import numpy as np

from server.config import ConsoleConfig
from server.console.door import start_viser
from server.console.panel import Panel
from server.console.plots import PLOT_COLUMNS, LivePlots
from server.console.scene import Scene
from server.machine.safety import safety_limits
from server.machine.trace import row_vector
from server.service.errors import ServiceError
from server.service.recorder import state_of
from server.service.service import Service

log = logging.getLogger("arcsync.console")

READOUT_HZ = 5.0
"""The readout labels' text is rewritten this often [Hz]: enough to read, and text is costly to lay out."""
IDLE_PERIOD_S = 0.5
"""With no browser connected the publisher only checks this often whether one has come [s]."""
SLOW_REFRESH_S = 1.0
"""Run list, loop figures and the estimate boxes are refreshed this often [s]."""
ARMED = ("enabled", "moving")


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
        with self.plot_panel.add_tab("Live plots"):
            self.frozen = self.server.gui.add_checkbox("freeze plots", initial_value=False)
            self.plot_status = self.server.gui.add_markdown("")
            self.plots = LivePlots(self.server.gui, cfg.plot_window_s, cfg.plot_points)
        self.plot_panel.dock_left()
        self.plot_panel.set_width(460)
        self.panel = Panel(self.server.gui, svc, cfg)
        self._events: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        svc.recorder.add_listener(self._events.put)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, name="arcsync-console", daemon=True)
        self._box: tuple[np.ndarray, np.ndarray] | None = None
        self._badge_key: tuple[Any, ...] | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        with contextlib.suppress(Exception):
            self.server.stop()

    # ---- the publisher ------------------------------------------------------------
    def _publish(self) -> None:
        period = 1.0 / self.cfg.scene_hz
        plot_every = 1.0 / self.cfg.plot_hz
        next_plot = next_slow = next_readout = time.monotonic()
        next_frame = time.monotonic()
        while not self._stop.is_set():
            if not self.server.get_clients():
                # Nobody is watching: drawing would only cost the API process CPU (and the GIL).
                self._drain_events()
                self._badge_key = None  # redraw the badge for whoever connects next
                self._stop.wait(IDLE_PERIOD_S)
                next_frame = next_plot = next_slow = next_readout = time.monotonic()
                continue
            try:
                now = time.monotonic()
                self._notify()
                readouts = now >= next_readout
                if readouts:
                    next_readout = now + 1.0 / READOUT_HZ
                with self.server.atomic():
                    self._update_scene(readouts)
                    if now >= next_plot:
                        next_plot = now + plot_every
                        self._update_plots()
                if now >= next_slow:
                    next_slow = now + SLOW_REFRESH_S
                    self._update_slow()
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
        status = self.svc.machine_status()
        key = (state, repr(status.get("fault")), status.get("controller"))
        if key != self._badge_key:
            self._badge_key = key
            self.panel.refresh_state(state, status.get("fault"), str(status.get("controller")))

    def _update_plots(self) -> None:
        if self.frozen.value:
            return
        n = int(self.cfg.plot_window_s / self.svc.dt_s)
        rows = self.svc.loop.ring.latest(n, columns=PLOT_COLUMNS)
        if len(rows) < 2:
            return
        lo, hi = self._box if self._box is not None else (None, None)
        self.plots.update(rows, lo, hi)
        self.plot_status.content = f"last {self.cfg.plot_window_s:g} s, to t = {rows[-1, 0]:.2f} s"

    def _update_slow(self) -> None:
        try:
            gains = self.svc.gains()
        except ServiceError:
            gains = None
        if gains is not None and "theta_min" in gains["gains"]:
            self._box = (np.asarray(gains["gains"]["theta_min"]), np.asarray(gains["gains"]["theta_max"]))
        elif gains is not None:
            self._box = None
        self.panel.refresh_slow(self.svc.loop_stats())

    def _notify(self) -> None:
        """Trips and e-stops become a notification on every connected client."""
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
            for client in self.server.get_clients().values():
                with contextlib.suppress(Exception):
                    client.add_notification(title, body or "", color="red", with_close_button=True)
