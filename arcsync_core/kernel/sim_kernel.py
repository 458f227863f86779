"""The simulated HAL's write in one compiled call: the DAC, the command lag and the plant over one
period, for one trial, in place on the HAL's own arrays (:meth:`server.hal.sim.SimHal.write`).

The arithmetic is that of :func:`.plant_kernel.dac` and of :func:`.plant_kernel.plant_step_batch`
for one trial (its :func:`.plant_kernel.load_trial` and :func:`.plant_kernel.trial_step`, in
the same order), so the axes move bit for bit as through :func:`arcsync_core.plant.dac_output`
and :func:`arcsync_core.plant.plant_step`; what it saves is their arrays and Python calls.

Shapes: ``command_v`` (3,) [V]; the drive now and the one queued behind the lag, ``drive_v`` and
``next_drive_v`` (1, 3) [V] (two arrays, never one); the true state ``x_mm``, ``v_mm_s`` (1, 3);
``truth`` (1, 4, 3) packed (``THETA1`` …); ``scale1``, ``scale2``, ``disturbance_v`` (3,);
``constants`` (3,) packed (``SUBSTEPS`` …); ``stuck`` (3,) 1 where an axis is seized, else 0;
``lag`` (3, 4) and ``work`` (6, 3) scratch.
"""

from __future__ import annotations

import math

from arcsync_core.kernel.jit import compiled
from arcsync_core.kernel.plant_kernel import (
    COULOMB,
    FAST_MM_S,
    INV_VS2,
    STATIC,
    SUBSTEPS,
    dac,
    load_trial,
    trial_step,
)
from arcsync_core.kernel.types import FloatArray

# Rows of ``work``.
_X, _V, _U, _INV_THETA2, _COULOMB, _STATIC = range(6)
N_WORK = 6


@compiled
def sim_write(
    command_v: FloatArray,
    drive_on: bool,
    lagged: bool,
    limit_v: float,
    step_v: float,
    drive_v: FloatArray,
    next_drive_v: FloatArray,
    x_mm: FloatArray,
    v_mm_s: FloatArray,
    truth: FloatArray,
    scale1: FloatArray,
    scale2: FloatArray,
    disturbance_v: FloatArray,
    constants: FloatArray,
    dt_s: float,
    stuck: FloatArray,
    lag: FloatArray,
    work: FloatArray,
    slow: FloatArray,
) -> bool:
    """One write: False, with nothing changed, when a command is not finite.  Otherwise the DAC's
    output of ``command_v`` when ``drive_on`` (enabled, no drive fault), else 0 V and nothing left
    queued; with ``lagged`` it is queued and the one queued before drives this period; then the
    plant over ``dt_s`` [s] holding that drive, a seized axis kept where it was, at rest."""
    for a in range(3):
        if not math.isfinite(command_v[a]):
            return False
    for a in range(3):
        out = dac(command_v[a], limit_v, step_v) if drive_on else 0.0
        if not drive_on:
            next_drive_v[0, a] = 0.0
        if lagged:
            drive_v[0, a] = next_drive_v[0, a]
            next_drive_v[0, a] = out
        else:
            drive_v[0, a] = out
    substeps = int(constants[SUBSTEPS])
    x = work[_X]
    v = work[_V]
    u = work[_U]
    inv_theta2 = work[_INV_THETA2]
    coulomb = work[_COULOMB]
    static = work[_STATIC]
    load_trial(0, x_mm, v_mm_s, drive_v, disturbance_v, truth, scale1, scale2, dt_s, substeps, lag, inv_theta2, u, x, v)
    for a in range(3):
        coulomb[a] = truth[0, COULOMB, a]
        static[a] = truth[0, STATIC, a]
    trial_step(
        x, v, u, lag, inv_theta2, coulomb, static, dt_s, substeps, constants[FAST_MM_S], constants[INV_VS2], slow
    )
    for a in range(3):
        if stuck[a] != 0.0:
            v_mm_s[0, a] = 0.0  # seized: the position it had, at rest
        else:
            x_mm[0, a] = x[a]
            v_mm_s[0, a] = v[a]
    return True
