"""The hardware-layer interface the control loop drives, whatever is behind it.

The loop calls, once per period and in this order: ``read()`` → ``estop_input()`` → (estimate,
controller step) → ``write(command_v)``.  ``enable()``/``disable()`` power the drives; a disabled HAL ignores
commands and outputs 0 V.  Any failure is a :class:`HalFault`: the loop then zeroes the
command, disables every axis and latches its own fault state.  Implementations never sleep or
read a clock for control purposes: the loop owns time and tells the HAL the tick it is on.

Besides the calls every HAL answers, the protocol declares the optional capabilities (command
lag, counters, EMCY, fault injection) with the value that means "not offered"; :class:`HalBase`
provides those defaults, so a HAL that offers none simply inherits it and callers read the
attributes instead of probing for them.  A new HAL is one module plus one line in
:mod:`server.hal.registry`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ArcsyncError

FloatArray = NDArray[np.float64]


class HalState(StrEnum):
    """The drives' power state as the HAL sees it."""

    DISABLED = "disabled"
    ENABLED = "enabled"
    FAULT = "fault"


class HalFault(ArcsyncError):
    """A hardware failure: feedback lost, a drive fault, a bus error.

    ``code`` is a short machine-readable name (``feedback_loss``, ``drive_fault``, ...),
    ``axis`` the axis index (0-2) or None when it concerns the whole machine.
    """

    def __init__(self, code: str, message: str, axis: int | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.axis = axis


@dataclass(frozen=True)
class HalInfo:
    """What the HAL reports about itself for ``GET /api/state``."""

    kind: str
    description: str


class Hal(Protocol):
    """One set of three axes: positions in mm, commands in V (the sim HAL's units)."""

    @property
    def info(self) -> HalInfo: ...

    @property
    def state(self) -> HalState: ...

    def read(self, tick: int) -> FloatArray:
        """Measured positions [mm], shape (3,), for loop tick ``tick``; HalFault on failure."""
        ...

    def write(self, tick: int, command_v: FloatArray) -> None:
        """Apply the command [V], shape (3,), until the next write; HalFault on failure."""
        ...

    def estop_input(self) -> bool:
        """Whether the e-stop input is active now (as of the last ``read``): a button wired to the
        drives or an I/O module, which the machine acts on every period like ``POST /api/estop``.
        A HAL without such an input returns False.  Never raises."""
        ...

    def enable(self) -> None:
        """Power the drives (bumpless: the loop has set its reference to the measured position)."""
        ...

    def disable(self) -> None:
        """Remove power: 0 V on every axis; always succeeds, even when faulted."""
        ...

    def reset(self) -> None:
        """Clear a latched drive fault (not an injected, persistent one); leaves the drives disabled."""
        ...

    def close(self) -> None:
        """Release resources; the HAL is unusable afterwards."""
        ...

    # ---- optional capabilities (HalBase: none offered) ----------------------------------
    @property
    def command_lag_cycles(self) -> int:
        """Periods between a ``write`` and the drives applying it: 0 (at once) or 1 (a CiA 402
        drive takes a synchronous RPDO at the next SYNC); the machine predicts that far ahead."""
        ...

    @property
    def counters(self) -> FloatArray | None:
        """The HAL's own counters for the loop's status block (at most ``HAL_SLOTS`` values;
        CANopen: cycles, late cycles, longest late run, heartbeat age per axis [s]), or None."""
        ...

    @property
    def reports_emcy(self) -> bool:
        """Whether the drives send emergency messages: then the status carries ``last_emcy``."""
        ...

    @property
    def last_emcy(self) -> str | None:
        """The last emergency message decoded (None: none since the last reset, or none reported)."""
        ...

    @property
    def can_inject(self) -> bool:
        """Whether :meth:`inject` works (the sim, emulated drives); real drives cannot."""
        ...

    @property
    def inject_options(self) -> frozenset[str]:
        """The keyword options :meth:`inject` takes besides kind, axis and jump (``emcy_code``, ...)."""
        ...

    def inject(self, kind: str, axis: int | None = None, jump_mm: float = 1.0, **options: int | None) -> None:
        """Start fault ``kind`` now (at ``axis``; ``jump_mm`` for an encoder jump); ParameterError
        on a bad kind, axis or option.  Only when :attr:`can_inject`."""
        ...


class HalBase:
    """The optional capabilities of :class:`Hal` at their "not offered" values: a HAL inherits
    this and overrides what it has (the required calls it writes itself)."""

    command_lag_cycles: int = 0
    counters: FloatArray | None = None
    reports_emcy: bool = False
    last_emcy: str | None = None
    can_inject: bool = False
    inject_options: frozenset[str] = frozenset()

    def inject(self, kind: str, axis: int | None = None, jump_mm: float = 1.0, **options: int | None) -> None:
        """Refuse: this HAL cannot inject faults (callers check :attr:`can_inject` first)."""
        raise NotImplementedError(f"{type(self).__name__}: this HAL cannot inject faults")
