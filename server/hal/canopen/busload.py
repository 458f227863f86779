"""Bus load of the cyclic CANopen traffic, computed (the virtual bus models no bit timing).

A classic CAN 2.0A data frame with ``n`` data bytes has 47 + 8n bits before stuffing (start,
11-bit identifier, control, CRC, delimiters, ACK, end of frame, interframe space).  Stuffing
inserts one bit after every five equal bits in the 34 + 8n bits from start of frame to the end
of the CRC; the worst case is ⌊(33 + 8n)/4⌋ extra bits (CiA / Bosch).  The check uses the worst
case: a bus that is fine only on average is not fine.
"""

from __future__ import annotations

from dataclasses import dataclass

MAX_BUS_LOAD = 0.70
"""Above this share of the bitrate the cyclic traffic is refused at start-up (the rest is
headroom for SDO, EMCY, heartbeats bursting and retransmissions)."""


def frame_bits(n_bytes: int, *, worst_case: bool = True) -> int:
    """Bits on the wire of one 11-bit-identifier data frame of ``n_bytes`` (0-8) data bytes."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"n_bytes: {n_bytes} must be in [0, 8]")
    bits = 47 + 8 * n_bytes
    if worst_case:
        bits += (33 + 8 * n_bytes) // 4
    return bits


@dataclass(frozen=True)
class BusLoad:
    """The cyclic traffic of one layout at one rate, and its share of the bitrate."""

    frames_per_cycle: int
    bits_per_cycle_nominal: int
    bits_per_cycle_worst: int
    cycle_hz: float
    heartbeat_bits_per_s: float
    bitrate_bit_s: int

    @property
    def load(self) -> float:
        """Worst-case share of the bitrate taken by the cyclic frames and the heartbeats (0-1+)."""
        return (self.bits_per_cycle_worst * self.cycle_hz + self.heartbeat_bits_per_s) / self.bitrate_bit_s

    @property
    def highest_rate_hz(self) -> float:
        """The highest cycle rate [Hz] that stays within :data:`MAX_BUS_LOAD` for this layout."""
        budget = MAX_BUS_LOAD * self.bitrate_bit_s - self.heartbeat_bits_per_s
        return max(0.0, budget / self.bits_per_cycle_worst)

    def describe(self) -> str:
        return (
            f"{self.frames_per_cycle} frames and {self.bits_per_cycle_nominal} bits per cycle "
            f"({self.bits_per_cycle_worst} with worst-case stuffing) at {self.cycle_hz:g} Hz, plus heartbeats, "
            f"is {100 * self.load:.1f} % of {self.bitrate_bit_s / 1000:g} kbit/s"
        )


def cyclic_load(
    frame_bytes: list[int],
    cycle_hz: float,
    bitrate_bit_s: int,
    n_nodes: int,
    heartbeat_period_s: float,
) -> BusLoad:
    """The load of ``frame_bytes`` (data bytes of every frame sent each cycle, SYNC included)
    at ``cycle_hz``, plus one 1-byte heartbeat per node every ``heartbeat_period_s``."""
    nominal = sum(frame_bits(n, worst_case=False) for n in frame_bytes)
    worst = sum(frame_bits(n) for n in frame_bytes)
    heartbeat = n_nodes * frame_bits(1) / heartbeat_period_s
    return BusLoad(len(frame_bytes), nominal, worst, cycle_hz, heartbeat, bitrate_bit_s)
