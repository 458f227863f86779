"""What the period's one compiled call (:func:`arcsync_core.kernel.live_kernel.live_period`) needs
beyond the machine's state arrays: the scalars of the controller and the estimator packed once,
scratch space it writes into and the period's outputs (command, errors), so that a period
allocates none of them.

:class:`PeriodStep` keeps them for one machine and packs ``setup`` again only when the active
controller or the estimator is another object than the one it was packed for (a switch, new
gains, identification's fit: the controllers are frozen, so a change is always a new object).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import AdaptiveController, AnyController
from arcsync_core.estimators import VelocityEstimator
from arcsync_core.kernel.estimator_kernel import OBSERVER
from arcsync_core.kernel.live_kernel import (
    ADAPTIVE_KIND,
    BLEND,
    CTRL_KIND,
    EST_KIND,
    LAG_S,
    LIMIT_V,
    N_SETUP,
    PID_KIND,
    POSITION_GAIN,
    PROJECTION_ON,
    ROBUST_ON,
    USE_FEED,
    W2,
)

FloatArray = NDArray[np.float64]


def pack_setup(
    out: FloatArray, controller: AnyController, estimator: VelocityEstimator, dt_s: float, lag_s: float
) -> None:
    """The scalars of ``controller``, ``estimator`` at period ``dt_s`` [s] and the command lag
    ``lag_s`` [s] into ``out`` (N_SETUP,), rows named in :mod:`arcsync_core.kernel.live_kernel`."""
    kind, blend, w2, position_gain = estimator.constants(dt_s)
    out[EST_KIND] = kind
    out[BLEND] = blend
    out[W2] = w2
    out[POSITION_GAIN] = position_gain
    out[USE_FEED] = 1.0 if (estimator.use_reference_acceleration and kind == OBSERVER) else 0.0
    if isinstance(controller, AdaptiveController):
        out[CTRL_KIND] = ADAPTIVE_KIND
        out[ROBUST_ON] = 1.0 if controller.robust else 0.0
        out[PROJECTION_ON] = 1.0 if controller.projection else 0.0
    else:
        out[CTRL_KIND] = PID_KIND
        out[ROBUST_ON] = out[PROJECTION_ON] = 0.0
    out[LIMIT_V] = controller.command_limit_v
    out[LAG_S] = lag_s


class PeriodOutputs:
    """One armed period's outputs, written by the compiled call: ``command_v`` (1, 3) [V] and
    ``errors_mm`` (2, 1, 3) [mm] (tracking, synchronisation), with ``tracking_mm`` and ``sync_mm``
    (1, 3) views of the latter made once."""

    __slots__ = ("command_v", "errors_mm", "sync_mm", "tracking_mm")

    def __init__(self) -> None:
        self.command_v = np.zeros((1, 3))
        self.errors_mm = np.zeros((2, 1, 3))
        self.tracking_mm = self.errors_mm[0]
        self.sync_mm = self.errors_mm[1]


class PeriodStep:
    """The packed scalars and the scratch space of one machine's compiled period."""

    def __init__(self, dt_s: float, lag_s: float) -> None:
        self.dt_s = dt_s
        self.lag_s = lag_s
        self.setup = np.zeros(N_SETUP)
        self.scratch = np.zeros((5, 3))
        """The controller's inputs predicted over the command lag (the kernel's own)."""
        self.no_integral = np.zeros((1, 3))
        """The PID integral's place under AC/ARC (never written)."""
        self.zero_reference = np.zeros(3)
        """A zero reference rate (never written): the acceleration of a period that closes no loop
        [mm/s²], and the velocity [mm/s] and acceleration of the hold."""
        self._packed_for: tuple[object, object] | None = None
        self._outputs = (PeriodOutputs(), PeriodOutputs())
        self._turn = 0

    def next_outputs(self) -> PeriodOutputs:
        """The outputs for the next armed period: the two sets in turn, so that what the machine
        keeps of the period before (its last command, which the lag predictor reads, and a move's
        last errors, which end its metrics when it is aborted) is never written over by the
        period after it, as when every period made new arrays."""
        self._turn ^= 1
        return self._outputs[self._turn]

    def set_lag(self, lag_s: float) -> None:
        """A new command lag [s]: ``setup`` is packed again at the next :meth:`prepare`."""
        self.lag_s = lag_s
        self._packed_for = None

    def prepare(self, controller: AnyController, estimator: VelocityEstimator) -> FloatArray:
        """``setup`` for ``controller`` and ``estimator``, packed again only when either changed."""
        packed_for = self._packed_for
        if packed_for is None or packed_for[0] is not controller or packed_for[1] is not estimator:
            pack_setup(self.setup, controller, estimator, self.dt_s, self.lag_s)
            self._packed_for = (controller, estimator)
        return self.setup
