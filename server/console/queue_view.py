"""The Queue folder of one operator's panel: the move under way and every queued move, each with
a Cancel that does what ``DELETE /api/moves/{id}`` does (the same service call, audited as
``console``).  Repeated Go clicks show as separate entries here, each cancellable on its own.

Rebuilt only when the list of queued moves changes (the panel's refresh, once a second, and at
once after this operator's Go or Cancel), so a queue at rest sends nothing.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from server.console.inputs import format_number
from server.service.service import Service

Act = Callable[[Any, str, Callable[[], object]], None]
"""The panel's action runner: ``act(event, what, action)``."""
QUEUE_ROWS = 10
"""Queued moves listed with their own Cancel (the oldest first); more are counted."""
RECENT_MOVES = 200
"""How many of the newest moves are looked through for queued and running ones."""


def move_text(move: dict[str, Any]) -> str:
    """``move 12 → 30, 30, 30 mm in 1 s`` (targets as typed, duration if given)."""
    targets = ", ".join(format_number(float(x)) for x in move.get("targets_mm") or ())
    duration = move.get("duration_s")
    tail = f" in {format_number(float(duration))} s" if duration is not None else ""
    return f"move {move['id']} → {targets} mm{tail}"


def queue_summary(running: list[dict[str, Any]], queued: list[dict[str, Any]]) -> str:
    """The folder's line above the Cancel buttons: what runs, how many wait."""
    now = "running: " + "; ".join(move_text(m) for m in running) if running else "nothing running"
    more = f" ({len(queued) - QUEUE_ROWS} more not listed)" if len(queued) > QUEUE_ROWS else ""
    waiting = f"{len(queued)} queued{more}" if queued else "queue empty"
    return f"{now} · {waiting}"


class QueueView:
    """Built inside the panel's Queue folder; :meth:`refresh` follows the move book."""

    def __init__(self, gui: Any, folder: Any, svc: Service, act: Act) -> None:
        self.gui = gui
        self.folder = folder
        self.svc = svc
        self._act = act
        self._lock = threading.Lock()
        self._shown: tuple[tuple[int, str], ...] | None = None
        self._buttons: list[Any] = []
        with folder:
            self.summary = gui.add_markdown("queue empty", order=0.0)

    def refresh(self) -> None:
        """Redraw the list if the running or queued moves changed (any thread)."""
        moves = self.svc.moves.recent(RECENT_MOVES)
        running = [m for m in moves if m.get("state") == "running"]
        queued = sorted((m for m in moves if m.get("state") == "queued"), key=lambda m: int(m["id"]))
        key = tuple((int(m["id"]), str(m.get("state"))) for m in (*running, *queued))
        with self._lock:
            if key == self._shown:
                return
            self._shown = key
            for button in self._buttons:
                button.remove()
            self._buttons = []
            self.summary.content = queue_summary(running, queued)
            with self.folder:
                for k, move in enumerate(queued[:QUEUE_ROWS]):
                    button = self.gui.add_button(f"Cancel {move_text(move)}", order=1.0 + k)
                    button.on_click(lambda event, move_id=int(move["id"]): self._cancel(event, move_id))
                    self._buttons.append(button)

    def _cancel(self, event: Any, move_id: int) -> None:
        def cancel() -> str:
            self.svc.cancel_move(move_id, actor="console")
            return f"Cancel: move {move_id} cancelled"

        try:
            self._act(event, f"Cancel move {move_id}", cancel)
        finally:
            self.refresh()
