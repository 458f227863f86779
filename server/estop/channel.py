"""The e-stop request in shared memory: raised by the e-stop listener, latched by the loop every period.

No pipe, no round trip, no lock: the listener bumps a request counter; the loop, at the start of
every period (before its command pipe), compares it with the count it has acknowledged, latches
the e-stop if it is higher, then writes the tick it latched at and the new acknowledged count.
The listener waits for that acknowledgement to answer its client.  Each slot has one writer, and
aligned 8-byte stores are atomic on the machines this runs on, so neither side can see half a
value; the loop writes the tick before the count, so a reader that sees the count sees its tick.
"""

from __future__ import annotations

import time
from multiprocessing.shared_memory import SharedMemory

import numpy as np

_REQUESTS, _ACKED, _ACK_TICK, _TICK = range(4)
_SLOTS = 4


class EstopChannel:
    """Created (and unlinked on :meth:`close`) by the API process when ``name`` is None; attached by
    the loop and the listener by name."""

    def __init__(self, name: str | None = None) -> None:
        self._shm = SharedMemory(name=name, create=name is None, size=_SLOTS * 8 if name is None else 0)
        self._owner = name is None
        buf = self._shm.buf
        assert buf is not None
        self._slots = np.ndarray((_SLOTS,), dtype=np.int64, buffer=buf)
        # The same slots as Python ints, for the loop's check every period: indexing a memoryview
        # makes an int, where numpy makes two array scalars and a numpy bool to compare them.
        self._words = buf[: _SLOTS * 8].cast("q")
        if self._owner:
            self._slots[:] = 0

    @property
    def name(self) -> str:
        return self._shm.name

    # ---- the listener's side -------------------------------------------------------------
    def request(self) -> int:
        """Raise an e-stop request; returns its number, to wait for with :meth:`wait_latched`."""
        n = int(self._slots[_REQUESTS]) + 1
        self._slots[_REQUESTS] = n
        return n

    def wait_latched(self, number: int, timeout_s: float, poll_s: float = 2e-4) -> int | None:
        """The tick at which the loop latched request ``number`` (or a later one), or None after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            if int(self._slots[_ACKED]) >= number:
                return int(self._slots[_ACK_TICK])
            if time.monotonic() >= deadline:
                return None
            time.sleep(poll_s)

    # ---- the loop's side -------------------------------------------------------------------
    def tick(self) -> int:
        """The loop's tick as of its last period (to say, in the loop's own time, how long a latch took)."""
        return int(self._slots[_TICK])

    def publish_tick(self, tick: int) -> None:
        """The loop, every period: the tick it is on."""
        self._slots[_TICK] = tick

    def pending(self) -> bool:
        """Whether a request is raised that the loop has not latched yet (one comparison per period)."""
        words = self._words
        return words[_REQUESTS] > words[_ACKED]

    def acknowledge(self, tick: int) -> None:
        """The loop latched every request raised so far at ``tick``."""
        requested = int(self._slots[_REQUESTS])
        self._slots[_ACK_TICK] = tick
        self._slots[_ACKED] = requested

    def close(self) -> None:
        del self._slots
        self._words.release()
        self._shm.close()
        if self._owner:
            self._shm.unlink()
