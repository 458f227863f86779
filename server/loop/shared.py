"""What the loop process and the API process share: shared-memory blocks the loop writes and the API reads.

- :class:`TelemetryRing`: trace rows (one per period) plus the period's timings, that readers poll
  without ever blocking the loop; a slow reader loses old rows, never slows the writer;
- :class:`StatusBlock`: loop statistics (counters, period and compute histograms, the HAL's
  counters), each a named field;
- :class:`SharedSnapshot`: the machine's status document, replaced whole under a sequence lock.
"""

from __future__ import annotations

from collections.abc import Sequence
from multiprocessing.shared_memory import SharedMemory

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ArcsyncError
from server.machine.trace import N_COLUMNS

FloatArray = NDArray[np.float64]

# Ring rows: the trace columns, then of that cycle [µs]: the period; the controller's compute
# (velocity estimate and controller step); the loop's whole busy time apart from the HAL
# (commands, trajectory, controller, interlocks, bookkeeping); the time inside the HAL.
RING_COLUMNS = N_COLUMNS + 4
PERIOD_COL = N_COLUMNS
COMPUTE_COL = N_COLUMNS + 1
BUSY_COL = N_COLUMNS + 2
HAL_COL = N_COLUMNS + 3
HIST_BIN_US = 50.0
HIST_BINS = 100  # periods: 0-5 ms in 50 µs bins; the last bin collects everything longer
COMPUTE_BIN_US = 2.0
COMPUTE_BINS = 100
"""Compute and busy times: 0-200 µs in 2 µs bins, the last bin collecting everything from 198 µs.

Fine enough to tell whether a p99 is within 2 % (20 µs) or 5 % (50 µs) of a 1 ms period, the
targets of both; a time past 200 µs (a fifth of the period) fails either target by far, and its
size shows in the ring rows' exact p99 (``/api/state``'s ``loop.p99_busy_us``).  Uniform bins,
as the Prometheus exposition (``server.api.prometheus``) names each bucket by ``COMPUTE_BIN_US``;
as many bins as before, so a scrape costs what it did."""
HAL_SLOTS = 6  # TPDO cycles, late cycles, longest run of late cycles, heartbeat age per axis [s]

# The status block's layout (float64 slots): eight named scalars (StatusBlock's fields), then the arrays.
_PEAK_FE = 8
_HIST = _PEAK_FE + 3
_CHIST = _HIST + HIST_BINS
_BHIST = _CHIST + COMPUTE_BINS
_HAL = _BHIST + COMPUTE_BINS
_SENT = _HAL + HAL_SLOTS
STATUS_SLOTS = _SENT + 1


class LoopError(ArcsyncError):
    """The loop process is not running or did not answer in time."""


class _SharedBlock:
    """A block of shared memory: created (and unlinked on close) by the loop's parent when
    ``name`` is None, attached by name otherwise.  Subclasses map numpy views onto :attr:`_buf`
    and list them in ``_VIEWS`` so that :meth:`close` can drop them before releasing the buffer."""

    _VIEWS: tuple[str, ...] = ()

    def __init__(self, name: str | None, size: int) -> None:
        self._shm = SharedMemory(name=name, create=name is None, size=size if name is None else 0)
        self._owner = name is None
        buf = self._shm.buf
        assert buf is not None
        self._buf = buf

    @property
    def name(self) -> str:
        return self._shm.name

    def close(self) -> None:
        # Drop our numpy views first, or the buffer cannot be released.
        for view in self._VIEWS:
            delattr(self, view)
        del self._buf
        self._shm.close()
        if self._owner:
            self._shm.unlink()


class TelemetryRing(_SharedBlock):
    """A single-writer ring of trace rows in shared memory.

    The writer stores the row and then bumps the counter; a reader takes rows below the
    counter and re-checks it afterwards, discarding any row the writer may have overwritten
    meanwhile.  Readers never block the writer.
    """

    _VIEWS = ("_count", "_rows")

    def __init__(self, capacity: int, name: str | None = None) -> None:
        super().__init__(name, 8 + capacity * RING_COLUMNS * 8)
        self.capacity = capacity
        buf = self._buf
        self._count = np.ndarray((1,), dtype=np.int64, buffer=buf, offset=0)
        self._rows = np.ndarray((capacity, RING_COLUMNS), dtype=np.float64, buffer=buf, offset=8)
        if self._owner:
            self._count[0] = 0

    @property
    def count(self) -> int:
        """How many rows have ever been written."""
        return int(self._count[0])

    def pretouch(self) -> None:
        """Fault every page of the rows into this process now (each row written back as it is).

        The writer calls it before its first period: otherwise the first pass through the ring
        takes a page fault every 14 rows (4 KiB of 280-byte rows), some 70 a second at 1 kHz for
        the ring's whole first minute, each in the middle of a period."""
        step = max(1, 4096 // (RING_COLUMNS * 8))  # rows closer than a page: every page is touched
        column = self._rows[::step, 0]
        column[:] = column.copy()

    def write(self, row: FloatArray) -> None:
        n = int(self._count[0])
        self._rows[n % self.capacity] = row
        self._count[0] = n + 1

    def read_since(self, index: int, columns: Sequence[int] | None = None) -> tuple[FloatArray, int, int]:
        """Rows written since ``index``: (rows (k, RING_COLUMNS), the next index, rows lost).

        ``columns`` picks some columns only (rows then have ``len(columns)``): a reader that wants
        two columns of 5,000 rows need not copy all of them.
        """
        end = int(self._count[0])
        start = max(index, end - self.capacity + 1)
        lost = start - index
        width = RING_COLUMNS if columns is None else len(columns)
        if end <= start:
            return np.empty((0, width)), end, max(lost, 0)
        idx = np.arange(start, end) % self.capacity
        rows = self._rows[idx].copy() if columns is None else self._rows[np.ix_(idx, np.asarray(columns))]
        # Anything the writer lapped while we copied is unreliable: drop it.
        after = int(self._count[0])
        overwritten = max(0, after - self.capacity + 1 - start)
        if overwritten:
            rows = rows[overwritten:]
            lost += overwritten
        return rows, end, lost

    def latest(self, n: int = 1, columns: Sequence[int] | None = None) -> FloatArray:
        """The newest ``n`` rows (fewer if fewer exist), oldest first; ``columns`` as in :meth:`read_since`."""
        end = int(self._count[0])
        rows, _, _ = self.read_since(max(0, end - n), columns)
        return rows


class _Slot:
    """One named float64 slot of the :class:`StatusBlock` (a descriptor: read and written as a float)."""

    def __init__(self, index: int) -> None:
        self.index = index

    def __get__(self, block: StatusBlock, owner: type[StatusBlock]) -> float:
        return float(block.values[self.index])

    def __set__(self, block: StatusBlock, value: float) -> None:
        block.values[self.index] = value


class StatusBlock(_SharedBlock):
    """Loop statistics in shared memory: written by the loop, read by the API (apart from
    :attr:`commands_sent`, which the API writes and the loop reads).

    Counters and figures are named slots (float64); the histograms, the peak following error and
    the HAL's counters are numpy views of their slots (writing into them writes the block).
    """

    _VIEWS = (
        "values",
        "peak_following_error_mm",
        "period_histogram",
        "compute_histogram",
        "busy_histogram",
        "hal_counters",
        "commands_sent_slot",
    )

    tick = _Slot(0)
    """The machine's tick after the last period."""
    cycles = _Slot(1)
    """Periods run."""
    late_periods = _Slot(2)
    """Periods longer than 1.5 sample periods."""
    overruns = _Slot(3)
    """Times the loop fell more than a period behind and restarted its schedule."""
    compute_max_us = _Slot(4)
    """Longest controller compute [µs]."""
    period_max_us = _Slot(5)
    """Longest period [µs]."""
    realtime = _Slot(6)
    """1.0 if the loop runs under SCHED_FIFO."""
    alive = _Slot(7)
    """Wall-clock time of the last period [s since the epoch]: the loop's heartbeat."""
    commands_sent = _Slot(_SENT)
    """Messages the API process has sent down the command pipe, counted after each send: the one
    slot the API writes.  The loop polls the pipe only in periods that find it changed (and every
    :data:`server.loop.process.PIPE_BACKSTOP_PERIODS`-th period in any case)."""

    def __init__(self, name: str | None = None) -> None:
        super().__init__(name, STATUS_SLOTS * 8)
        self.values = np.ndarray((STATUS_SLOTS,), dtype=np.float64, buffer=self._buf)
        values = self.values
        self.peak_following_error_mm = values[_PEAK_FE : _PEAK_FE + 3]
        """The peak following error per axis [mm], (3,), written every cycle."""
        self.period_histogram = values[_HIST : _HIST + HIST_BINS]
        """Periods in HIST_BIN_US bins (the last collects everything longer), (HIST_BINS,)."""
        self.compute_histogram = values[_CHIST : _CHIST + COMPUTE_BINS]
        """Controller compute times in COMPUTE_BIN_US bins, (COMPUTE_BINS,)."""
        self.busy_histogram = values[_BHIST : _BHIST + COMPUTE_BINS]
        """The loop's busy time without the HAL, same bins, (COMPUTE_BINS,)."""
        self.hal_counters = values[_HAL : _HAL + HAL_SLOTS]
        """The HAL's own counters if it keeps any (CANopen: TPDO cycles, late cycles, longest run of
        late cycles, heartbeat age per axis [s]), (HAL_SLOTS,)."""
        self.commands_sent_slot = values[_SENT : _SENT + 1]
        """:attr:`commands_sent` as a (1,) view, for the loop's read every period."""
        if self._owner:
            values[:] = 0.0


class SharedSnapshot(_SharedBlock):
    """One small JSON document in shared memory, replaced whole by the loop, read by the API.

    A sequence lock: the writer makes the sequence odd, writes, makes it even again; a reader
    copies between two reads of an equal, even sequence, and otherwise retries.  So a reader
    never blocks the loop and never sees half a document.  The loop publishes the machine's
    status here whenever a command or an event may have changed it, so that ``GET /api/state``
    needs no round trip through the loop (which answers only at cycle boundaries).
    """

    SIZE = 64 * 1024

    _VIEWS = ("_head", "_data")

    def __init__(self, name: str | None = None) -> None:
        super().__init__(name, self.SIZE)
        buf = self._buf
        self._head = np.ndarray((2,), dtype=np.int64, buffer=buf, offset=0)  # sequence, length
        self._data = np.ndarray((self.SIZE - 16,), dtype=np.uint8, buffer=buf, offset=16)
        if self._owner:
            self._head[:] = 0

    @property
    def sequence(self) -> int:
        """Even and growing: changes whenever a new document is published."""
        return int(self._head[0])

    def publish(self, document: bytes) -> None:
        if len(document) > len(self._data):
            raise LoopError(f"status: {len(document)} bytes do not fit the {len(self._data)} byte snapshot")
        seq = int(self._head[0])
        self._head[0] = seq + 1
        self._data[: len(document)] = np.frombuffer(document, dtype=np.uint8)
        self._head[1] = len(document)
        self._head[0] = seq + 2

    def read(self, attempts: int = 100) -> tuple[int, bytes] | None:
        """(sequence, document), or None if nothing is published yet or the writer kept interfering."""
        for _ in range(attempts):
            before = int(self._head[0])
            if before == 0:
                return None
            if before % 2:
                continue
            length = int(self._head[1])
            document = self._data[:length].tobytes()
            if int(self._head[0]) == before:
                return before, document
        return None


def attach_ring(name: str) -> TelemetryRing:
    """The ring of that name, its capacity read from its size."""
    shm = SharedMemory(name=name)
    capacity = (shm.size - 8) // (RING_COLUMNS * 8)
    shm.close()
    return TelemetryRing(capacity, name)
