"""The closed loop with a one-period command lag, for the CANopen families of a campaign.

A CiA 402 drive in cyclic synchronous torque mode applies the command of its RPDO at the next
SYNC: every command acts one period late.  The live loop compensates with the predictor of
:mod:`server.machine.lag`; this loop runs the same plant, estimator, predictor and controller over
N trials at once, a sample at a time through the step APIs (each step compiled), exactly as the
machine and the sim HAL with ``command_lag_cycles: 1`` string them together.  The compiled batch
kernel has no lag, so without one :func:`arcsync_core.simulate.simulate` is used instead.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import AdaptiveController, AdaptiveState, AnyController, sync_error
from arcsync_core.metrics import MetricsAccumulator, RunMetrics
from arcsync_core.plant import PlantState, dac_output, encoder_read, plant_step
from arcsync_core.sim_types import Scenario, trial_draws
from server.machine.lag import lag_compensated

FloatArray = NDArray[np.float64]


def simulate_lagged(
    scenario: Scenario, controller: AnyController, model_theta: FloatArray, n_trials: int, seed: int
) -> tuple[RunMetrics, bool]:
    """``n_trials`` plant draws from ``seed`` (the draws of :func:`simulate`), each command applied
    one period late; the controller's inputs carried forward over the lag by the predictor on the
    adaptive estimates in force (or ``model_theta``, (3, 3) per axis θ1, θ2, d, for a controller
    without estimates, as the machine takes an adaptive controller's initial estimates).

    Returns the run's metrics and whether the state stayed finite."""
    truth, noise_rng = trial_draws(scenario, n_trials, seed, None)
    plant = scenario.plant
    dt = scenario.sample_period_s
    start_mm, _, _ = scenario.trajectory.sample(0.0)
    state = PlantState.at_rest(n_trials, start_mm)
    measured = encoder_read(plant, state.position_mm, noise_rng)
    est_state = scenario.estimator.init(measured)
    ctrl_state = controller.init(measured)
    box = (controller.theta_min, controller.theta_max) if isinstance(controller, AdaptiveController) else None
    acc = MetricsAccumulator(n_trials, box, controller.command_limit_v)
    time_s: FloatArray = np.asarray(np.arange(scenario.n_samples) * dt, dtype=np.float64)
    desired_all, vd_all, ad_all = scenario.trajectory.sample(time_s)
    fixed_theta = np.broadcast_to(model_theta, (n_trials, 3, 3))
    last_command = np.zeros((n_trials, 3))
    pending_drive = np.zeros((n_trials, 3))  # what the drives apply this period: last period's command
    tracking = sync = np.zeros((n_trials, 3))
    for k in range(scenario.n_samples):
        xd, vd, ad = desired_all[k], vd_all[k], ad_all[k]
        if k > 0:
            measured = encoder_read(plant, state.position_mm, noise_rng)
        velocity, est_state = scenario.estimator.step(est_state, measured, dt, ad)
        estimates = ctrl_state.estimates if isinstance(ctrl_state, AdaptiveState) else None
        theta = fixed_theta if estimates is None else estimates
        measurement, reference = lag_compensated(dt, measured, velocity, last_command, theta, (xd, vd, ad))
        command, ctrl_state = controller.step(ctrl_state, measurement, reference, dt)
        drive, pending_drive = pending_drive, dac_output(plant, command)
        tracking = xd - measured
        sync = sync_error(tracking)
        new_estimates = ctrl_state.estimates if isinstance(ctrl_state, AdaptiveState) else None
        acc.add(tracking, sync, drive, command, new_estimates)
        last_command = command
        state = plant_step(plant, truth, state, drive, float(time_s[k]), dt)
    metrics = acc.finish(tracking, sync)
    finite = bool(np.all(np.isfinite(state.position_mm)))
    return metrics, finite and metrics.finite
