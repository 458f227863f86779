"""Which operator consoles are open in which browser, so that Lock in one tab drops them all.

Every tab of a browser shares its cookies, but each tab's console keeps the role its WebSocket
opened with.  So ``POST /api/session`` gives the browser an id of its own (a second HttpOnly
cookie, :data:`BROWSER_COOKIE`, kept across Lock), the relay registers each operator socket
under it, and ``DELETE /api/session`` (Lock) sets the lock event of every operator socket of
that browser: the relay closes them (:data:`LOCKED_CLOSE`), and viser's client, reconnecting
without the token cookie, comes back as a watcher.  This holds for a tab whose page script
never ran (the landing page also tells its other tabs to reload, by BroadcastChannel).

Used on the API's event loop only (the relay and the session routes are async): no lock needed.
"""

from __future__ import annotations

import asyncio
import secrets

BROWSER_COOKIE = "arcsync_browser"
LOCKED_CLOSE = 4401
"""WebSocket close code of an operator's socket whose browser was locked."""


def new_browser_id() -> str:
    return secrets.token_urlsafe(16)


class OperatorSockets:
    """Lock events of the open operator sockets, by browser id."""

    def __init__(self) -> None:
        self._by_browser: dict[str, set[asyncio.Event]] = {}

    def register(self, browser_id: str) -> asyncio.Event:
        """A new operator socket of ``browser_id``: the event set when that browser locks."""
        event = asyncio.Event()
        self._by_browser.setdefault(browser_id, set()).add(event)
        return event

    def unregister(self, browser_id: str, event: asyncio.Event) -> None:
        events = self._by_browser.get(browser_id)
        if events is not None:
            events.discard(event)
            if not events:
                del self._by_browser[browser_id]

    def lock(self, browser_id: str) -> int:
        """Set the lock event of every operator socket of ``browser_id``; how many there were."""
        events = self._by_browser.pop(browser_id, set())
        for event in events:
            event.set()
        return len(events)
