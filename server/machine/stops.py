"""Controlled stops that end with the torque removed (disable while moving; e-stop of category 1)."""

from __future__ import annotations

from dataclasses import dataclass

from arcsync_core.trajectory import StopRamp
from server.machine.trace import MachineState


@dataclass
class Braking:
    """A controlled stop that ends with the torque removed: disable while moving, and e-stop of
    category 1 (IEC 60204-1: a controlled stop, then power removed).

    The machine is already in ``then`` (disabled or estop: motion is refused from the first
    instant); the loop keeps closing the loop on ``ramp`` until it ends, or until
    ``deadline_tick`` whatever happens, and then disables the HAL.
    """

    ramp: StopRamp
    then: MachineState
    deadline_tick: int
    reason: str
