"""The closed loop of :func:`arcsync_core.simulate.simulate` run in compiled code, trials in parallel.

This module prepares what the kernel (:func:`arcsync_core.kernel.closed_loop.run_trials`) reads:
the reference, load scales and disturbance per sample (computed with numpy exactly as the
stepped loop computes them each sample), the plant draws packed per trial, the controller's
gains packed as its step takes them, the encoder noise drawn from the same stream in the same
order; then runs it in chunks of samples and turns its accumulators into a :class:`SimResult`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import AdaptiveController, AnyController, PidController
from arcsync_core.errors import ParameterError
from arcsync_core.kernel.closed_loop import ADAPTIVE, N_PLANT_CONSTANTS, PID, block_size, run_trials
from arcsync_core.kernel.estimator_kernel import OBSERVER
from arcsync_core.kernel.plant_kernel import STRIBECK_NEGLIGIBLE
from arcsync_core.metrics import MetricsAccumulator
from arcsync_core.plant import N_AXES, PlantParams, PlantState, PlantTruth, encoder_read
from arcsync_core.sim_types import Scenario, SimResult, Traces, trial_draws

FloatArray = NDArray[np.float64]

CHUNK_SAMPLES = 2000
"""Samples per kernel call when a run reports progress or draws encoder noise: bounds the noise
held at once to CHUNK_SAMPLES × n × 3 numbers and gives ~100 progress reports on long runs."""

# numba's default "workqueue" thread pool may not be entered by two threads at once (it aborts
# the process): parallel runs from different threads (the API's experiments) take turns.
_PARALLEL = threading.Lock()


@dataclass(frozen=True)
class KernelController:
    """A controller as the kernel takes it: its kind code, packed gains (see
    :mod:`arcsync_core.kernel.controller_kernel`), initial estimates (zeros for PID) and flags."""

    kind: int
    params: FloatArray
    theta0: FloatArray
    robust: bool
    projection: bool
    command_limit_v: float


def available_workers() -> int:
    """The threads numba may spread trials over (the cores it sees, or NUMBA_NUM_THREADS)."""
    return int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]


def kernel_controller(controller: AnyController) -> KernelController | None:
    """The kernel's view of ``controller``, or None for a kind it does not implement (a
    subclass may have changed the law, so only the classes themselves qualify)."""
    if type(controller) is AdaptiveController:
        return KernelController(
            ADAPTIVE,
            controller.kernel_params(),
            controller.theta0,
            controller.robust,
            controller.projection,
            controller.command_limit_v,
        )
    if type(controller) is PidController:
        zeros = np.zeros((N_AXES, N_AXES))
        return KernelController(PID, controller.kernel_params(), zeros, False, False, controller.command_limit_v)
    return None


def load_scales_per_sample(params: PlantParams, time_s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """θ1 and θ2 multipliers at every sample time, (K, 3) each: :func:`arcsync_core.plant.load_scales`
    evaluated on the whole grid with the same arithmetic."""
    s1 = np.ones((time_s.shape[0], N_AXES))
    s2 = np.ones((time_s.shape[0], N_AXES))
    for change in params.load_changes:
        if change.ramp_s == 0.0:
            f = np.where(time_s < change.time_s, 0.0, 1.0)
        else:
            f = np.where(time_s < change.time_s, 0.0, np.minimum(1.0, (time_s - change.time_s) / change.ramp_s))
        s1[:, change.axis] *= 1.0 + (change.theta1_scale - 1.0) * f
        s2[:, change.axis] *= 1.0 + (change.theta2_scale - 1.0) * f
    return s1, s2


def disturbance_per_sample(params: PlantParams, time_s: FloatArray) -> FloatArray:
    """w(t_k) [V], (K, 3): :func:`arcsync_core.plant.disturbance_v` on the whole grid."""
    if params.disturbance_amplitude_v == 0.0:
        return np.zeros((time_s.shape[0], N_AXES))
    phase = 2.0 * np.pi * np.arange(N_AXES) / N_AXES
    out: FloatArray = params.disturbance_amplitude_v * np.sin(
        2.0 * np.pi * params.disturbance_frequency_hz * time_s[:, None] + phase
    )
    return out


def plant_constants(params: PlantParams, dt_s: float, command_limit_v: float) -> FloatArray:
    """The kernel's packed plant constants (see ``closed_loop.P_*``)."""
    out = np.empty(N_PLANT_CONSTANTS)
    out[:] = (
        dt_s,
        params.substeps,
        STRIBECK_NEGLIGIBLE * params.stribeck_velocity_mm_s,
        -1.0 / params.stribeck_velocity_mm_s**2,
        params.encoder_mm_per_count,
        params.command_limit_v,
        params.dac_step_v,
        command_limit_v,
    )
    return out


def run_compiled(
    scenario: Scenario,
    controller: AnyController,
    n_trials: int,
    seed: int,
    *,
    record_trials: int = 10,
    truth: PlantTruth | None = None,
    initial_state: PlantState | None = None,
    true_velocity: bool = False,
    progress: Callable[[float], None] | None = None,
    workers: int | None = None,
) -> SimResult:
    """:func:`arcsync_core.simulate.simulate` for a controller the kernel implements; same
    arguments, same draws, same numbers.  ``workers``: threads to spread the trials over
    (1 … the cores numba sees; default all of them)."""
    ctrl = kernel_controller(controller)
    if ctrl is None:
        raise ParameterError(f"controller {controller.kind!r}: the compiled kernel does not implement it")
    max_workers = available_workers()
    threads = max_workers if workers is None else workers
    if not 1 <= threads <= max_workers:
        raise ParameterError(f"workers: {workers} must be in [1, {max_workers}] (the cores available)")
    truth, noise_rng = trial_draws(scenario, n_trials, seed, truth)
    plant = scenario.plant
    dt = scenario.sample_period_s
    k_total = scenario.n_samples
    start_mm, _, _ = scenario.trajectory.sample(0.0)
    state = initial_state or PlantState.at_rest(n_trials, start_mm)
    x = np.array(state.position_mm, dtype=np.float64, copy=True)
    v = np.array(state.velocity_mm_s, dtype=np.float64, copy=True)
    measured = encoder_read(plant, x, noise_rng)
    estimator = scenario.estimator
    est_state = estimator.init(measured)
    est_kind, blend, w2, position_gain = estimator.constants(dt)
    use_feed = estimator.use_reference_acceleration and est_kind == OBSERVER
    adaptive = ctrl.kind == ADAPTIVE
    integral = np.zeros((n_trials, N_AXES))
    theta = np.broadcast_to(ctrl.theta0, (n_trials, N_AXES, 3)).copy()

    time_s: FloatArray = np.asarray(np.arange(k_total) * dt, dtype=np.float64)
    desired_all, vd_all, ad_all = scenario.trajectory.sample(time_s)
    desired_all = np.ascontiguousarray(desired_all, dtype=np.float64)
    vd_all = np.ascontiguousarray(vd_all, dtype=np.float64)
    ad_all = np.ascontiguousarray(ad_all, dtype=np.float64)
    scale1, scale2 = load_scales_per_sample(plant, time_s)
    disturbance = disturbance_per_sample(plant, time_s)
    packed_truth = truth.packed
    constants = plant_constants(plant, dt, ctrl.command_limit_v)
    estimator_constants = np.array([blend, w2, position_gain])

    acc = np.zeros((n_trials, 7, N_AXES))
    est_min = np.zeros((n_trials, N_AXES, 3))
    est_max = np.zeros((n_trials, N_AXES, 3))
    last_tracking = np.zeros((n_trials, N_AXES))
    last_sync = np.zeros((n_trials, N_AXES))
    rec = min(record_trials, n_trials)
    traces = np.zeros((6, rec, k_total, N_AXES))
    estimate_traces = np.zeros((rec if adaptive else 0, k_total, N_AXES, 3))

    noisy = plant.position_noise_mm > 0.0
    chunk = CHUNK_SAMPLES if (noisy or progress is not None) else max(k_total, 1)
    no_noise = np.zeros((0, n_trials, N_AXES))
    for k0 in range(0, k_total, chunk):
        k1 = min(k0 + chunk, k_total)
        first_noisy = max(k0, 1)
        noise = no_noise
        if noisy and k1 > first_noisy:
            noise = noise_rng.normal(0.0, plant.position_noise_mm, (k1 - first_noisy, n_trials, N_AXES))
        with _PARALLEL:
            previous = numba.get_num_threads()
            numba.set_num_threads(threads)
            try:
                run_trials(
                    k0,
                    k1,
                    desired_all,
                    vd_all,
                    ad_all,
                    scale1,
                    scale2,
                    disturbance,
                    noise,
                    first_noisy,
                    packed_truth,
                    constants,
                    est_kind,
                    estimator_constants,
                    use_feed,
                    true_velocity,
                    ctrl.kind,
                    ctrl.params,
                    ctrl.robust,
                    ctrl.projection,
                    x,
                    v,
                    measured,
                    est_state.position_mm,
                    est_state.velocity_mm_s,
                    integral,
                    theta,
                    acc,
                    est_min,
                    est_max,
                    last_tracking,
                    last_sync,
                    traces,
                    estimate_traces,
                    block_size(n_trials, threads),
                )
            finally:
                numba.set_num_threads(previous)
        if progress is not None:
            progress(k1 / k_total)

    box = (controller.theta_min, controller.theta_max) if isinstance(controller, AdaptiveController) else None
    metrics_acc = MetricsAccumulator(n_trials, box, ctrl.command_limit_v)
    metrics_acc.load(acc, est_min if adaptive else None, est_max if adaptive else None, k_total)
    metrics = metrics_acc.finish(last_tracking, last_sync)
    finite = bool(np.all(np.isfinite(x)))
    message = "ok" if finite else "the state became non-finite"
    result_traces = Traces(
        time_s,
        desired_all,
        traces[0],
        traces[1],
        traces[2],
        traces[3],
        traces[4],
        traces[5],
        estimate_traces if adaptive else None,
    )
    return SimResult(controller.kind, n_trials, seed, metrics, result_traces, truth, finite and metrics.finite, message)
