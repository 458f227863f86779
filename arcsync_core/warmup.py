"""Compile or load the kernel before a loop's first period, say how long it took, then freeze it.

numba compiles a function the first time it is called with new argument types.  Inside a 1 kHz
loop that would be a stall of seconds, so every process that runs periods calls :func:`warm_up`
first: it drives each public step API (plant, DAC, estimators, controllers, metrics, the batch)
once with the argument types the loop and the simulator use, which loads the machine code from
the disk cache or, on a fresh machine, compiles it.  :func:`freeze` then forbids compiling: a
call with argument types nobody warmed up raises ``TypeError`` at once (and the loop trips)
instead of stalling.  The time and whether anything was compiled are returned for the caller
to report; nothing is hidden.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType

import numba
import numpy as np

from arcsync_core.controllers import AdaptiveController, Measurement, PidController, Reference
from arcsync_core.estimators import ESTIMATORS, VelocityEstimator
from arcsync_core.kernel import (
    closed_loop,
    controller_kernel,
    estimator_kernel,
    exp_kernel,
    live_kernel,
    metrics_kernel,
    period_kernel,
    plant_kernel,
    sim_kernel,
)
from arcsync_core.kernel.jit import cache_dir
from arcsync_core.metrics import MetricsAccumulator
from arcsync_core.plant import PlantParams, PlantState, dac_output, encoder_read, nominal_truth, plant_step
from arcsync_core.sim_types import Scenario
from arcsync_core.simulate import simulate
from arcsync_core.trajectory import plan_move, plan_stop

_MODULES: tuple[ModuleType, ...] = (
    exp_kernel,
    plant_kernel,
    estimator_kernel,
    controller_kernel,
    metrics_kernel,
    period_kernel,
    live_kernel,
    sim_kernel,
    closed_loop,
)


@dataclass(frozen=True)
class WarmUp:
    """What :func:`warm_up` did: ``seconds`` it took, how many functions it ``compiled`` (0: all
    came from the cache) and the cache folder."""

    seconds: float
    compiled: int
    cache: str

    def describe(self) -> str:
        """One line for a log: loaded or compiled, how long, where the cache is."""
        if self.compiled:
            return (
                f"kernel: compiled {self.compiled} functions in {self.seconds:.1f} s "
                f"(first run of this version on this machine; cached in {self.cache})"
            )
        return f"kernel: loaded from the cache in {self.seconds:.2f} s ({self.cache})"


def dispatchers() -> list[numba.core.registry.CPUDispatcher]:
    """Every compiled function of the kernel."""
    found = []
    for module in _MODULES:
        for value in vars(module).values():
            if isinstance(value, numba.core.registry.CPUDispatcher) and value.__module__ == module.__name__:
                found.append(value)
    return found


def _misses() -> int:
    return sum(sum(d.stats.cache_misses.values()) for d in dispatchers())


def warm_up(*, batch: bool = True) -> WarmUp:
    """Call every step API once with the loop's and the simulator's argument types (and, with
    ``batch``, the parallel closed loop for each controller kind); see the module docstring."""
    t0 = time.perf_counter()
    before = _misses()
    theta1 = np.array([0.0025, 0.003, 0.002])
    theta2 = np.array([0.05, 0.06, 0.04])
    plant = PlantParams(theta1, theta2)
    truth = nominal_truth(plant, 0.2)
    state = PlantState.at_rest(1)
    one = np.zeros((1, 3))
    plant_step(plant, truth, state, dac_output(plant, one), 0.0, 1e-3)
    encoder_read(plant, state.position_mm)
    box = np.stack([theta1, theta2, np.zeros(3)], -1)
    lower = np.stack([0.5 * theta1, 0.5 * theta2, -np.ones(3)], -1)
    upper = np.stack([2.0 * theta1, 2.0 * theta2, np.ones(3)], -1)
    arc = AdaptiveController(
        np.full(3, 40.0), np.full(3, 30.0), np.full(3, 0.3), np.ones((3, 3)) * 1e-5, lower, upper, box, np.ones((3, 3))
    )
    pid = PidController(np.full(3, 50.0), np.full(3, 100.0), np.full(3, 0.5))
    row = np.zeros(3)
    for kind in ESTIMATORS:
        estimator = VelocityEstimator(kind=kind)
        estimator.step(estimator.init(one), one, 1e-3, row)
        estimator.step(estimator.init(one), one, 1e-3)
    for ctrl in (arc, pid):
        command, ctrl_state = ctrl.step(ctrl.init(one), Measurement(one, one), Reference(row, row, row), 1e-3)
        metrics = MetricsAccumulator(1, None, 10.0)
        metrics.add(one, one, command, command, getattr(ctrl_state, "estimates", None))
    _warm_period()
    if batch:
        move = plan_move([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], "cycloidal", duration_s=0.01)
        scenario = Scenario(plant, move, 1e-3, 0.01)
        for ctrl in (arc, pid):
            simulate(scenario, ctrl, 2, 0)
    return WarmUp(time.perf_counter() - t0, _misses() - before, str(cache_dir()))


def _strided(shape: tuple[int, ...], *, writeable: bool = True) -> np.ndarray:
    """Zeros of ``shape`` as a non-contiguous view (numba's layout "A"), read-only unless ``writeable``."""
    wide = np.zeros((*shape[:-1], 2 * shape[-1]))
    view = wide[..., ::2]
    view.flags.writeable = writeable
    return view


def _strided_input(shape: tuple[int, ...]) -> np.ndarray:
    return _strided(shape, writeable=False)


def _warm_period() -> None:
    """The live loop's own per-period calls (:mod:`arcsync_core.kernel.period_kernel`): the
    reference samples through ``Move.sample`` and ``StopRamp.sample``, and the screens and row
    with the machine's arrays (contiguous, writeable) and once more with the most general kind,
    non-contiguous and (the inputs) read-only, which a frozen kernel runs for an array of any
    other layout or a read-only one, rather than refuse it."""
    move = plan_move([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], "cycloidal", duration_s=0.01)
    move.sample(0.005)
    plan_stop(np.zeros(3), np.ones(3), np.ones(3), 0.0).sample(0.1)
    for given, out in ((np.zeros, np.zeros), (_strided_input, _strided)):
        vector, matrix, row = given((3,)), out((3, 3)), out((31,))
        period_kernel.scale_path(matrix, vector, vector, 0.5, 1.0, 1.0)
        period_kernel.stop_ramp_sample(matrix, vector, vector, 1.0, 0.0, 1.0, 0.5)
        one, estimates, errors = given((1, 3)), given((1, 3, 3)), out((2, 1, 3))
        bounds, peak = given((period_kernel.N_BOUNDS, 3)), out((3,))
        period_kernel.write_vectors(row, 4, vector, one, one, given((2, 1, 3)), one, estimates, 22)
        period_kernel.screen_period(
            vector, vector, one, one, one, estimates, True, bounds, True, peak, errors, row, 4, 22
        )
        _warm_live(given, out)


def _warm_live(given: Callable[[tuple[int, ...]], np.ndarray], out: Callable[[tuple[int, ...]], np.ndarray]) -> None:
    """The live loop's compiled period (:mod:`arcsync_core.kernel.live_kernel`), armed and idle,
    with inputs made by ``given`` and the arrays it writes by ``out`` (see :func:`_warm_period`)."""
    setup = given((live_kernel.N_SETUP,))
    vector, one, estimates, theta = given((3,)), given((1, 3)), given((1, 3, 3)), out((1, 3, 3))
    state_position, state_velocity, integral, command = out((1, 3)), out((1, 3)), out((1, 3)), out((1, 3))
    params, bounds = given((controller_kernel.N_PARAMS, 3)), given((period_kernel.N_BOUNDS, 3))
    scratch, peak, errors, row = out((5, 3)), out((3,)), out((2, 1, 3)), out((31,))
    live_kernel.live_period(
        setup, state_position, state_velocity, one, vector, vector, vector, 1e-3, params, one, estimates,
        integral, theta, command, scratch, bounds, True, peak, errors, row, 4, 22,
    )  # fmt: skip
    live_kernel.idle_period(setup, state_position, state_velocity, one, vector, 1e-3, estimates, row, 4, 22)
    acc, est_min, est_max = out((1, 7, 3)), out((1, 3, 3)), out((1, 3, 3))
    for with_estimates in (True, False):
        live_kernel.add_period_metrics(acc, est_min, est_max, errors, command, 10.0, theta, with_estimates, True)
    # The sim HAL's write: its own arrays, and the command as given.
    drive, next_drive, x, v = out((1, 3)), out((1, 3)), out((1, 3)), out((1, 3))
    truth = given((1, 4, 3))
    constants = np.array([10.0, 1.0, -1.0])
    sim_kernel.sim_write(
        vector, True, True, 10.0, 0.0, drive, next_drive, x, v, truth, vector, vector, vector, constants, 1e-3,
        out((3,)), out((3, 4)), out((sim_kernel.N_WORK, 3)), out((3,)),
    )  # fmt: skip


def freeze() -> None:
    """Forbid compiling from now on (see the module docstring); :func:`warm_up` first."""
    for dispatcher in dispatchers():
        # Functions only ever inlined into others have no signatures of their own to keep.
        if dispatcher.signatures:
            dispatcher.disable_compile()


def main() -> None:
    """``python -m arcsync_core.warmup``: compile (or load) the whole kernel now and say how long
    it took, so that the first server or test does not pay for it unannounced."""
    print(warm_up().describe())


if __name__ == "__main__":
    main()
