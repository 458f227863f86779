"""The closed loop over N trials × 3 axes, trials as an array dimension.

Per sample k (period Ts): read the encoder → estimate velocity → controller step → DAC → plant
for one period.  The controller, estimator and plant are the same objects the live loop uses;
this module only strings them together in time.  Metrics are accumulated as the run goes, so
a 1,000-trial batch needs no full trace; full traces are kept for the first ``record_trials``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import (
    AdaptiveController,
    AdaptiveState,
    AnyController,
    Measurement,
    Reference,
    sync_error,
)
from arcsync_core.metrics import MetricsAccumulator
from arcsync_core.plant import (
    PlantParams,
    PlantState,
    PlantTruth,
    dac_output,
    encoder_read,
    plant_step,
)
from arcsync_core.sim_types import Scenario, SimResult, Traces, trial_draws
from arcsync_core.simulate_compiled import kernel_controller, run_compiled

FloatArray = NDArray[np.float64]

__all__ = ["Scenario", "SimResult", "Traces", "simulate", "simulate_stepped"]


def simulate(
    scenario: Scenario,
    controller: AnyController,
    n_trials: int,
    seed: int,
    *,
    record_trials: int = 10,
    truth: PlantTruth | None = None,
    initial_state: PlantState | None = None,
    measure: Callable[[PlantParams, FloatArray, np.random.Generator], FloatArray] | None = None,
    true_velocity: bool = False,
    progress: Callable[[float], None] | None = None,
    workers: int | None = None,
) -> SimResult:
    """Run the closed loop for ``n_trials`` plant draws from ``seed``; deterministic per seed.

    ``truth`` overrides the draws (e.g. one known plant); ``initial_state`` the start at rest
    on the trajectory's start; ``true_velocity`` feeds the controller the plant's velocity
    instead of an estimate (for continuous-time checks).  ``progress`` gets the fraction done.

    The registered controllers run whole trials in the compiled kernel
    (:mod:`arcsync_core.kernel.closed_loop`), over ``workers`` threads (default: every core
    numba sees); the results do not depend on ``workers``.  A custom ``measure``, or a
    controller the kernel does not know, runs the same loop a sample at a time through the
    step APIs (:func:`simulate_stepped`).
    """
    kernel = kernel_controller(controller)
    if measure is not None or kernel is None:
        return simulate_stepped(
            scenario,
            controller,
            n_trials,
            seed,
            record_trials=record_trials,
            truth=truth,
            initial_state=initial_state,
            measure=measure,
            true_velocity=true_velocity,
            progress=progress,
        )
    return run_compiled(
        scenario,
        controller,
        n_trials,
        seed,
        record_trials=record_trials,
        truth=truth,
        initial_state=initial_state,
        true_velocity=true_velocity,
        progress=progress,
        workers=workers,
    )


def simulate_stepped(
    scenario: Scenario,
    controller: AnyController,
    n_trials: int,
    seed: int,
    *,
    record_trials: int = 10,
    truth: PlantTruth | None = None,
    initial_state: PlantState | None = None,
    measure: Callable[[PlantParams, FloatArray, np.random.Generator], FloatArray] | None = None,
    true_velocity: bool = False,
    progress: Callable[[float], None] | None = None,
) -> SimResult:
    """:func:`simulate` a sample at a time through the step APIs (each step still compiled):
    for a custom ``measure`` and for controllers without a kernel; the reference the compiled
    loop is tested against."""
    truth, noise_rng = trial_draws(scenario, n_trials, seed, truth)
    plant = scenario.plant
    read = measure or encoder_read
    dt = scenario.sample_period_s
    k_total = scenario.n_samples
    start_mm, _, _ = scenario.trajectory.sample(0.0)
    state = initial_state or PlantState.at_rest(n_trials, start_mm)
    measured = read(plant, state.position_mm, noise_rng)
    est_state = scenario.estimator.init(measured)
    ctrl_state = controller.init(measured)

    rec = min(record_trials, n_trials)
    time_s: FloatArray = np.asarray(np.arange(k_total) * dt, dtype=np.float64)
    desired_all, vd_all, ad_all = scenario.trajectory.sample(time_s)
    adaptive = isinstance(controller, AdaptiveController)
    box = (controller.theta_min, controller.theta_max) if isinstance(controller, AdaptiveController) else None
    acc = MetricsAccumulator(n_trials, box, controller.command_limit_v)
    tr = {name: np.zeros((rec, k_total, 3)) for name in ("measured", "true", "velocity", "tracking", "sync", "command")}
    est_trace = np.zeros((rec, k_total, 3, 3)) if adaptive else None
    every = max(1, k_total // 100)
    for k in range(k_total):
        t = float(time_s[k])
        ref = Reference(desired_all[k], vd_all[k], ad_all[k])
        if k > 0:
            measured = read(plant, state.position_mm, noise_rng)
        if true_velocity:
            velocity = state.velocity_mm_s
        else:
            velocity, est_state = scenario.estimator.step(est_state, measured, dt, ad_all[k])
        meas = Measurement(measured, velocity)
        command, ctrl_state = controller.step(ctrl_state, meas, ref, dt)
        drive = dac_output(plant, command)
        tracking = desired_all[k] - measured
        sync = sync_error(tracking)
        estimates = ctrl_state.estimates if isinstance(ctrl_state, AdaptiveState) else None
        acc.add(tracking, sync, drive, command, estimates)
        if rec:
            tr["measured"][:, k] = measured[:rec]
            tr["true"][:, k] = state.position_mm[:rec]
            tr["velocity"][:, k] = velocity[:rec]
            tr["tracking"][:, k] = tracking[:rec]
            tr["sync"][:, k] = sync[:rec]
            tr["command"][:, k] = drive[:rec]
            if est_trace is not None and estimates is not None:
                est_trace[:, k] = estimates[:rec]
        state = plant_step(plant, truth, state, drive, t, dt)
        if progress is not None and (k % every == 0 or k == k_total - 1):
            progress((k + 1) / k_total)
    metrics = acc.finish(tracking, sync)
    finite = bool(np.all(np.isfinite(state.position_mm)))
    message = "ok" if finite else "the state became non-finite"
    traces = Traces(
        time_s,
        desired_all,
        tr["measured"],
        tr["true"],
        tr["velocity"],
        tr["tracking"],
        tr["sync"],
        tr["command"],
        est_trace,
    )
    return SimResult(controller.kind, n_trials, seed, metrics, traces, truth, finite and metrics.finite, message)
