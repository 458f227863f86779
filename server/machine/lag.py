"""The Smith predictor for a HAL whose commands act a period late (CANopen: the RPDO applies at the next SYNC)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import Measurement, Reference

FloatArray = NDArray[np.float64]


def lag_compensated(
    lag_s: float,
    measured_mm: FloatArray,
    velocity_mm_s: FloatArray,
    last_command_v: FloatArray,
    theta: FloatArray,
    reference: tuple[FloatArray, FloatArray, FloatArray],
) -> tuple[Measurement, Reference]:
    """The controller's inputs for a command that acts ``lag_s`` [s] from now.

    ``measured_mm``, ``velocity_mm_s``, ``last_command_v``: (1, 3); ``theta``: (1, 3, 3) per axis
    (θ1, θ2, d); ``reference``: desired position, velocity, acceleration, (3,) each.  Until then
    the drives apply the previous command, so the axes are carried forward over the lag τ with the
    acceleration that command produces on the model θ1 a + θ2 v + d = u: x + v·τ + a·τ²/2 and
    v + a·τ.  The reference is carried forward with its own derivatives (over one period of a
    cycloidal move the neglected jerk term is below 10⁻⁵ mm).  Without the previous command in the
    prediction the loop would not know its own delayed action and rings.
    """
    xd, vd, ad = reference
    tau = lag_s
    accel = (last_command_v - theta[..., 1] * velocity_mm_s - theta[..., 2]) / theta[..., 0]
    measured_ahead = measured_mm + velocity_mm_s * tau + 0.5 * accel * tau * tau
    return (
        Measurement(measured_ahead, velocity_mm_s + accel * tau),
        Reference(xd + vd * tau + 0.5 * ad * tau * tau, vd + ad * tau, ad),
    )
