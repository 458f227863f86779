"""This master's own heartbeat, which every drive watches (0x1016) and quick-stops without."""

from __future__ import annotations

import logging
import threading
import time

import canopen

from server.hal.canopen.layout import NMT_OPERATIONAL

log = logging.getLogger("arcsync.canopen")


class HeartbeatProducer:
    """This master's heartbeat: a 1-byte frame (NMT state OPERATIONAL) at 0x700 + ``node_id`` every
    ``period_s`` [s], from a thread of its own on absolute deadlines.  :meth:`pause` stops the
    frames (a real stop: nothing is sent) until :meth:`resume`."""

    def __init__(self, network: canopen.Network, node_id: int, period_s: float) -> None:
        self._network = network
        self._cob_id = 0x700 + node_id
        self._period_s = period_s
        self._paused = False
        self._stop = threading.Event()
        self.last_sent_at = 0.0
        """``time.time()`` [s] of the last heartbeat sent (0: none yet)."""
        self._thread = threading.Thread(target=self._run, name="arcsync-master-heartbeat", daemon=True)

    def start(self) -> None:
        self._send()
        self._thread.start()

    def _send(self) -> None:
        self._network.send_message(self._cob_id, bytes([NMT_OPERATIONAL]))
        self.last_sent_at = time.time()

    def _run(self) -> None:
        due = time.monotonic() + self._period_s
        while not self._stop.wait(max(0.0, due - time.monotonic())):
            if not self._paused:
                try:
                    self._send()
                except Exception:  # the bus went away under us: the drives will notice, as they should
                    log.exception("canopen: master heartbeat not sent")
            due += self._period_s
            if due < time.monotonic():  # held off for a whole period: do not burst to catch up
                due = time.monotonic() + self._period_s

    def pause(self) -> None:
        self._paused = True

    def resume(self) -> None:
        if self._paused:
            self._paused = False
            self._send()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
