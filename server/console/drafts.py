"""What an operator typed, kept across a reconnect of the same browser tab.

viser gives a reconnected socket a new client, and the console builds that client a new
:class:`~server.console.panel.Panel` with every field at its default: targets typed as 40 / 60 / 80
came back as 0, and the next Go asked for a move nobody typed.  So each operator's panel is built
through a :class:`RecordingGui`, which notes its input fields in order, and a :class:`Form` over
them keeps what the operator typed: a value the browser sent (an update with a client) is a
draft, a value the server put there (its defaults, the gains in force after an Apply) is not.
When the socket closes the console keeps the drafts in a :class:`DraftBook` under the tab's id
(the relay's ``x-arcsync-tab``, see :mod:`server.console.door`); the panel built for the next
socket of that tab gets them back.  Nothing is applied by it: a restored target is text in a
field, as it was before the reconnect.

The drafts are the API process's memory: a restart of the service forgets them (as it forgets
the queue: a restart never resumes anything by itself).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

INPUT_ADDERS = frozenset(
    {"add_text", "add_number", "add_dropdown", "add_slider", "add_checkbox", "add_vector2", "add_vector3"}
)
"""viser GUI calls that add a field an operator types or picks in."""
KEEP_S = 3600.0
"""How long a closed tab's drafts are kept for its next socket [s]."""
MAX_TABS = 256
"""At most this many closed tabs' drafts are kept (the oldest go first)."""


class RecordingGui:
    """A viser GUI API (``ClientHandle.gui``) that notes, in order, every input field added through it."""

    def __init__(self, gui: Any) -> None:
        self._gui = gui
        self.inputs: list[Any] = []

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._gui, name)
        if name not in INPUT_ADDERS:
            return attr

        def add(*args: Any, **kwargs: Any) -> Any:
            handle = attr(*args, **kwargs)
            self.inputs.append(handle)
            return handle

        return add


def _key(index: int, handle: Any) -> str:
    """A field's name in a draft: its place among the panel's fields and its label (a panel built
    from the same config has the same fields in the same order)."""
    return f"{index}:{handle.label}"


class Form:
    """The input fields of one panel and which of them hold what the operator typed."""

    def __init__(self, inputs: list[Any]) -> None:
        self._inputs = list(inputs)
        self._lock = threading.Lock()
        self._typed: dict[str, Any] = {}
        for index, handle in enumerate(self._inputs):
            handle.on_update(self._noter(_key(index, handle)))

    def _noter(self, key: str) -> Callable[[Any], None]:
        def noted(event: Any) -> None:
            with self._lock:
                if event.client_id is None:
                    self._typed.pop(key, None)  # the server set it: its value stands, no draft
                else:
                    self._typed[key] = event.target.value

        return noted

    def typed(self) -> dict[str, Any]:
        """What the operator typed and the server has not replaced since, by field."""
        with self._lock:
            return dict(self._typed)

    def fill(self, typed: dict[str, Any]) -> int:
        """Put ``typed`` back into the fields it names; how many it filled (unknown names are skipped)."""
        filled = 0
        for index, handle in enumerate(self._inputs):
            key = _key(index, handle)
            if key not in typed:
                continue
            try:
                handle.value = typed[key]
            except (TypeError, ValueError, AssertionError):
                continue  # a field whose kind changed since (another config): left at its default
            with self._lock:
                self._typed[key] = typed[key]  # still the operator's, though the server wrote it back
            filled += 1
        return filled


class DraftBook:
    """Closed tabs' drafts by tab id, each for :data:`KEEP_S`, at most :data:`MAX_TABS` of them."""

    def __init__(self, keep_s: float = KEEP_S, max_tabs: int = MAX_TABS, clock: Callable[[], float] = time.monotonic):
        self.keep_s = keep_s
        self.max_tabs = max_tabs
        self._clock = clock
        self._lock = threading.Lock()
        self._book: OrderedDict[str, tuple[float, dict[str, Any]]] = OrderedDict()

    def keep(self, tab: str, typed: dict[str, Any]) -> None:
        """Keep ``typed`` for ``tab``'s next socket (nothing typed: forget the tab)."""
        with self._lock:
            self._book.pop(tab, None)
            if typed:
                self._book[tab] = (self._clock(), dict(typed))
            while len(self._book) > self.max_tabs:
                self._book.popitem(last=False)

    def take(self, tab: str) -> dict[str, Any]:
        """``tab``'s drafts, once (empty if none, or kept longer than :attr:`keep_s`)."""
        with self._lock:
            kept = self._book.pop(tab, None)
        if kept is None or self._clock() - kept[0] > self.keep_s:
            return {}
        return kept[1]
