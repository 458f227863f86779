"""The core benchmark: how fast the batch simulator, the period's maths and the sim HAL are, side by side.

All figures are taken in the same call so that they share the machine's state at that moment
(the machine is shared and noisy, so the ratios are what count, not the absolute times):

1. **Batch** — wall time of one :func:`arcsync_core.simulate.simulate` of ``n_trials`` trials
   with the given ARC controller over every core numba sees, and the same batch on one core
   (medians of interleaved repeats):
   the wall time per trial [ms], the per-trial real-time factor, and the parallel speed-up.
2. **python-control reference** — the same closed loop, one trial, written as a continuous
   nonlinear system for ``control.nlsys`` and solved by ``control.input_output_response``
   over the scenario's time grid.  What it models and what it does not: the plant's θ1, θ2,
   load changes and disturbance, the controller's law on the *true* position and velocity with
   its continuous adaptation and projection, and smooth Coulomb friction fc·tanh(v / 0.5 mm/s);
   not the encoder or DAC quantisation, the velocity estimator, stiction and Stribeck friction,
   or the zero-order hold of the 1 kHz loop (see :func:`python_control_reference`).  Its
   per-trial wall time [ms] divided by the batch's, and by one unbatched trial's, are the
   speed-ups.
3. **Same loop check** — with quantisation, stiction, friction and the estimator switched off
   in both, python-control's trajectory is compared with batch trial 0's: the largest position
   difference [mm] must be below :data:`AGREEMENT_TOLERANCE_MM` (what is left is the sampled
   loop's zero-order hold and Euler adaptation against the continuous ones), else the speed-up
   compares different problems.
4. **Period step** — the wall time of one 3-axis velocity estimate + ARC step for a single
   trial [µs] (what the live loop computes each period), p50 and p99 over many calls.
5. **Sim HAL plant step** — one ``SimHal.write`` (DAC and plant over a period) [µs], p50/p99.
6. **Single trial** — ``simulate(..., n_trials=1)``: its real-time factor and its speed-up over
   python-control.

:func:`format_core_bench` prints each figure against its target (the ``TARGET_*`` constants).
"""

from __future__ import annotations

import contextlib
import os
import statistics
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import control
import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import (
    AdaptiveController,
    Measurement,
    Reference,
    project_update,
)
from arcsync_core.errors import ParameterError
from arcsync_core.kernel.live_kernel import live_period
from arcsync_core.kernel.period_kernel import MEASURED_LOW, N_BOUNDS, REFERENCE_LOW
from arcsync_core.plant import N_AXES, PlantTruth, disturbance_v, load_scales
from arcsync_core.simulate import Scenario, simulate
from arcsync_core.simulate_compiled import available_workers
from arcsync_core.warmup import warm_up
from server.hal.sim import SimHal
from server.machine.step import PeriodStep
from server.machine.trace import ESTIMATES_AT, N_COLUMNS, VECTORS_AT

FloatArray = NDArray[np.float64]

TARGET_SPEEDUP = 1000.0
"""The batch must beat the python-control reference by this factor per trial."""
TARGET_SINGLE_SPEEDUP = 100.0
"""One unbatched trial must beat the python-control reference by this factor."""
TARGET_STEP_SHARE = 0.05
"""One period step (its median cost) may use at most this share of the sample period."""
TARGET_STEP_P99_SHARE = 0.01
"""The period step's p99 may use at most this share of the sample period."""
TARGET_PLANT_P99_SHARE = 0.02
"""The sim HAL's plant step's p99 may use at most this share of the sample period."""
TARGET_PARALLEL = 1.6
"""The batch on every core (when there are two or more) must beat one core by this factor."""
TARGET_REALTIME = 200.0
"""The batch must simulate at least this many trial-seconds per wall second."""

AGREEMENT_TOLERANCE_MM = 0.002
"""python-control's trajectory and batch trial 0's, both without quantisation, friction and the
estimator, may differ by at most this much [mm] anywhere on the reference move (30 mm): an
eighth of an encoder count.  What separates them is the sampled loop's zero-order hold and Euler
adaptation against the continuous ones: 0.45 µm on the reference scenario (2026-12-15), while a
controller with a tenth of the gain K in the batch differs by tens of µm."""

REFERENCE_MAX_FINAL_ERROR_MM = 0.5
"""The python-control trial must end within this tracking error [mm] or the ratio is void."""

FRICTION_SMOOTHING_MM_S = 0.5
"""Velocity scale [mm/s] of the reference's smooth Coulomb friction fc·tanh(v / this).

Small enough that friction is at 96 % of fc at 1 mm/s, large enough that the ODE stays
non-stiff for the default explicit solver (the slope fc/(θ1·0.5) is a few hundred 1/s, the
same order as the closed loop's own poles), so the reference is not slowed by the smoothing.
"""

DEFAULT_STEP_REPETITIONS = 20_000
"""Controller steps timed for the p50/p99 figures; enough for a stable p99 (200 samples above)."""

_STEP_WARMUP = 500
"""Untimed steps before the timed ones, so that first-call costs do not land in the p99."""

_N_PARAMS = 3
_N_STATES = 2 * N_AXES + N_AXES * _N_PARAMS


@dataclass(frozen=True)
class CoreBenchResult:
    """Every figure of one benchmark run, as plain numbers.

    Times: ``*_s`` seconds, ``*_ms`` milliseconds, ``*_us`` microseconds.  Real-time factors
    are simulated seconds per wall second.  ``python_control_final_error_mm`` is the largest
    |x_d − x| over the axes at the end of the reference trial [mm], the check that it tracked;
    ``reference_deviation_mm`` the largest |x_python-control − x_batch trial 0| of the
    same-loop check [mm].  ``step_us_*`` time one estimate + controller step of the period.
    ``failed`` names the figures that missed their targets (empty: all met).
    """

    n_trials: int
    batch_wall_s: float
    batch_per_trial_ms: float
    python_control_per_trial_ms: float
    speedup_vs_python_control: float
    step_us_p50: float
    step_us_p99: float
    step_share_of_period: float
    single_trial_realtime_factor: float
    batch_realtime_factor_per_trial: float
    python_control_final_error_mm: float
    sample_period_s: float
    observe_s: float
    workers: int = 1
    batch_one_core_wall_s: float = 0.0
    parallel_speedup: float = 0.0
    single_trial_ms: float = 0.0
    single_trial_speedup_vs_python_control: float = 0.0
    step_p99_share_of_period: float = 0.0
    plant_step_us_p50: float = 0.0
    plant_step_us_p99: float = 0.0
    plant_step_p99_share_of_period: float = 0.0
    hal_read_us_p50: float = 0.0
    hal_read_us_p99: float = 0.0
    reference_deviation_mm: float = 0.0
    reference_tolerance_mm: float = AGREEMENT_TOLERANCE_MM
    kernel_warmup_s: float = 0.0
    step_timed_realtime: bool = False
    failed: tuple[str, ...] = ()


def _reference_params(scenario: Scenario, controller: AdaptiveController, truth: PlantTruth) -> dict[str, Any]:
    """The parameters the continuous closed loop reads, passed through python-control's ``params``."""
    return {
        "scenario": scenario,
        "controller": controller,
        "theta1": truth.theta1_v_s2_mm[0].copy(),
        "theta2": truth.theta2_v_s_mm[0].copy(),
        "coulomb": truth.coulomb_v[0].copy(),
    }


def _closed_loop_rhs(t: float, xs: FloatArray, u: FloatArray, params: dict[str, Any]) -> FloatArray:
    """d/dt of the continuous closed loop: 3 axes' position [mm], velocity [mm/s], 9 estimates.

    The reference is sampled from the trajectory at ``t`` (no inputs), the controller sees the
    true position and velocity, and the law is the controller's own (``sliding`` and
    ``robust_gain``), with its Euler update turned back into the rate it approximates.
    """
    scenario: Scenario = params["scenario"]
    ctrl: AdaptiveController = params["controller"]
    pos = xs[0:N_AXES]
    vel = xs[N_AXES : 2 * N_AXES]
    theta = xs[2 * N_AXES :].reshape(N_AXES, _N_PARAMS)
    xd, vd, ad = scenario.trajectory.sample(t)
    # The controller's methods work on (n, 3) batches: this is a batch of one.
    meas = Measurement(pos[None, :], vel[None, :])
    ref = Reference(xd, vd, ad)
    z2, alpha2 = ctrl.sliding(meas, ref)
    z, alpha = z2[0], alpha2[0]
    raw = theta[:, 0] * alpha + theta[:, 1] * vel + theta[:, 2] + ctrl.k_v_s_mm * z
    if ctrl.robust:
        raw = raw + 0.25 * ctrl.robust_gain(alpha2, meas.velocity_mm_s)[0] * z
    command = np.clip(raw, -ctrl.command_limit_v, ctrl.command_limit_v)
    # As in the discrete law: no adaptation on an axis whose command the plant did not get.
    gate = z * (raw == command)
    phi = np.stack((alpha, vel, np.ones(N_AXES)), axis=-1)
    theta_rate = ctrl.gamma * gate[:, None] * phi
    if ctrl.projection:
        # Continuous eq. (18): an estimate at its bound stops, rather than the discrete clip.
        theta_rate = project_update(theta, theta_rate, ctrl.theta_min, ctrl.theta_max)

    s1, s2 = load_scales(scenario.plant, t)
    theta1 = params["theta1"] * s1
    theta2 = params["theta2"] * s2
    friction = params["coulomb"] * np.tanh(vel / FRICTION_SMOOTHING_MM_S)  # zero in the same-loop check
    drive = command - disturbance_v(scenario.plant, t)
    acc = (drive - theta2 * vel - friction) / theta1
    return np.concatenate((vel, acc, theta_rate.reshape(-1)))


def _closed_loop_output(t: float, xs: FloatArray, u: FloatArray, params: dict[str, Any]) -> FloatArray:
    """The three axes' positions [mm]."""
    return xs[0:N_AXES]


def python_control_reference(
    scenario: Scenario, controller: AdaptiveController, truth: PlantTruth, *, trajectory: bool = False
) -> tuple[float, float] | tuple[float, float, FloatArray]:
    """Solve one trial of the closed loop with python-control; (wall time [s], final error [mm]).

    The system: per axis θ1 ẍ + θ2 ẋ + fc·tanh(ẋ / 0.5 mm/s) + w(t) = v, with v the
    controller's law on the true x and ẋ (no encoder, no DAC quantisation, no velocity
    estimator, no stiction or Stribeck friction: a smooth Coulomb term only) and the estimates
    following dθ̂/dt = γ ⊙ Z φ, projected at the box.  Load changes and the disturbance are
    kept, since they are continuous functions of time.  ``truth`` is one trial's plant, shape
    ``(1, 3)``.  The time grid is the scenario's samples plus the end point, 0 … ``observe_s``.
    Only ``input_output_response`` is timed; building the system is not part of a run.
    With ``trajectory``, the positions at every grid point, (K + 1, 3) [mm], come third.
    """
    if truth.n_trials != 1:
        raise ParameterError(f"truth: the reference runs one trial, got {truth.n_trials}")
    names = [f"{q}{i}" for q in ("x", "v") for i in range(N_AXES)]
    names += [f"theta{i}_{j}" for i in range(N_AXES) for j in range(_N_PARAMS)]
    system = control.nlsys(
        _closed_loop_rhs,
        _closed_loop_output,
        states=names,
        inputs=0,
        outputs=[f"x{i}" for i in range(N_AXES)],
        params=_reference_params(scenario, controller, truth),
        name="arc_closed_loop",
    )
    timepts = np.arange(scenario.n_samples + 1) * scenario.sample_period_s
    start_mm, _, _ = scenario.trajectory.sample(0.0)
    x0 = np.concatenate((start_mm, np.zeros(N_AXES), controller.theta0.reshape(-1)))
    t0 = time.perf_counter()
    response = control.input_output_response(system, timepts, 0.0, x0)
    wall_s = time.perf_counter() - t0
    desired_end, _, _ = scenario.trajectory.sample(float(timepts[-1]))
    outputs = np.asarray(response.outputs)
    final_error = float(np.max(np.abs(desired_end - outputs[:, -1])))
    if trajectory:
        return wall_s, final_error, outputs.T.copy()
    return wall_s, final_error


@contextlib.contextmanager
def realtime(priority: int) -> Iterator[bool]:
    """Run the block under SCHED_FIFO ``priority``, as the loop process runs its periods (yields
    whether it was granted), and put the normal policy back after.  The per-call timings are
    then the code's and the CPU's, not the other processes' on a shared machine."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        yield False
        return
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError):
        yield False
        return
    try:
        yield True
    finally:
        os.sched_setscheduler(0, before[0], before[1])


def time_controller_step(
    scenario: Scenario, controller: AdaptiveController, repetitions: int = DEFAULT_STEP_REPETITIONS
) -> tuple[float, float]:
    """p50 and p99 [µs] of one period's maths for a single trial, as the live loop computes it:
    its one compiled call (:func:`arcsync_core.kernel.live_kernel.live_period`, what the loop
    reports as compute), which makes the 3-axis velocity estimate, the controller step with its
    state updated in place, and the period's screens (all passing here, as in a healthy run);
    with the sim HAL's command lag, 0, there is no prediction.

    The inputs cycle through the scenario's reference with a small tracking error (0.05 mm
    behind) so the step sees the values it sees in a run, and the states are fed forward as in
    the live loop.  Each call is timed alone with ``perf_counter_ns``; the timer's own cost is
    left in, as the live loop pays it too.
    """
    if repetitions < 1:
        raise ParameterError(f"step_repetitions: {repetitions} must be >= 1")
    dt = scenario.sample_period_s
    times: FloatArray = np.arange(scenario.n_samples, dtype=np.float64) * dt
    xd, vd, ad = scenario.trajectory.sample(times)
    # Built before timing: constructing the inputs is the caller's cost, not the step's.
    inputs = [(xd[k][None, :] - 0.05, np.array(xd[k]), np.array(vd[k]), np.array(ad[k])) for k in range(len(times))]
    estimator = scenario.estimator
    est_state = estimator.init(inputs[0][0])
    estimates = controller.init(inputs[0][0]).estimates
    step = PeriodStep(dt, 0.0)
    setup = step.prepare(controller, estimator)
    params = controller.kernel_params()
    last_command, command = np.zeros((1, N_AXES)), np.zeros((1, N_AXES))
    errors, row, peak = np.empty((2, 1, N_AXES)), np.empty(N_COLUMNS), np.zeros(N_AXES)
    bounds = _open_bounds()
    n = len(inputs)
    clock = time.perf_counter_ns
    samples = np.empty(repetitions, dtype=np.int64)
    position, velocity = est_state.position_mm, est_state.velocity_mm_s
    for k in range(-_STEP_WARMUP, repetitions):
        x, xd_k, vd_k, ad_k = inputs[k % n]
        t0 = clock()
        live_period(
            setup, position, velocity, x, xd_k, vd_k, ad_k, dt, params, last_command, estimates,
            step.no_integral, estimates, command, step.scratch, bounds, True, peak, errors, row,
            VECTORS_AT, ESTIMATES_AT,
        )  # fmt: skip
        t1 = clock()
        if k >= 0:
            samples[k] = t1 - t0
    p50, p99 = np.percentile(samples, [50.0, 99.0])
    return float(p50) / 1e3, float(p99) / 1e3


def _open_bounds() -> FloatArray:
    """Screens' bounds (N_BOUNDS, 3) that every finite period passes, so that each screen runs."""
    bounds = np.full((N_BOUNDS, N_AXES), 1e12)
    bounds[REFERENCE_LOW] = bounds[MEASURED_LOW] = -1e12
    return bounds


def time_sim_hal(
    scenario: Scenario, seed: int, repetitions: int = DEFAULT_STEP_REPETITIONS
) -> tuple[float, float, float, float]:
    """p50, p99 [µs] of one ``SimHal.write`` (the DAC and the plant over one period) and of one
    ``SimHal.read``, on the scenario's plant (trial 0 of ``seed``), enabled, driven by a slow
    sine of a few volts so that the axes move, reverse and stick as in a run."""
    hal = SimHal.from_seed(scenario.plant, scenario.sample_period_s, seed)
    hal.enable()
    clock = time.perf_counter_ns
    writes = np.empty(repetitions, dtype=np.int64)
    reads = np.empty(repetitions, dtype=np.int64)
    phase = 2.0 * np.pi * np.arange(N_AXES) / N_AXES
    commands = [3.0 * np.sin(2.0 * np.pi * 2.0 * k * scenario.sample_period_s + phase) for k in range(2000)]
    for k in range(-_STEP_WARMUP, repetitions):
        tick = k + _STEP_WARMUP
        t0 = clock()
        hal.read(tick)
        t1 = clock()
        hal.write(tick, commands[tick % len(commands)])
        t2 = clock()
        if k >= 0:
            reads[k] = t1 - t0
            writes[k] = t2 - t1
    hal.close()
    w50, w99 = np.percentile(writes, [50.0, 99.0])
    r50, r99 = np.percentile(reads, [50.0, 99.0])
    return float(w50) / 1e3, float(w99) / 1e3, float(r50) / 1e3, float(r99) / 1e3


def same_loop_deviation(scenario: Scenario, controller: AdaptiveController, truth: PlantTruth) -> float:
    """The largest |x_python-control(t_k) − x_batch(t_k)| [mm] over samples and axes, with the
    encoder, the DAC, friction and the estimator switched off in both (the batch feeds the
    controller the true velocity), on ``truth``'s θ1, θ2: the check that the reference solves
    the loop the batch runs."""
    plain = replace(scenario.plant, encoder_mm_per_count=0.0, dac_bits=0, position_noise_mm=0.0)
    plain_scenario = replace(scenario, plant=plain)
    zeros = np.zeros_like(truth.coulomb_v)
    frictionless = PlantTruth(truth.theta1_v_s2_mm, truth.theta2_v_s_mm, zeros, zeros)
    batch = simulate(plain_scenario, controller, 1, 0, truth=frictionless, true_velocity=True, record_trials=1)
    _, _, reference = python_control_reference(plain_scenario, controller, frictionless, trajectory=True)  # type: ignore[misc]
    k = batch.traces.true_position_mm.shape[1]
    return float(np.max(np.abs(reference[:k] - batch.traces.true_position_mm[0])))


def run_core_bench(
    scenario: Scenario,
    controller: AdaptiveController,
    *,
    n_trials: int = 1000,
    seed: int = 0,
    reference_trials: int = 3,
    batch_repeats: int = 3,
    step_repetitions: int = DEFAULT_STEP_REPETITIONS,
    realtime_priority: int = 0,
) -> CoreBenchResult:
    """Measure the figures of the module docstring in one go; see :class:`CoreBenchResult`.

    ``realtime_priority`` > 0 times the period step and the sim HAL under SCHED_FIFO at that
    priority (the loop's own, from the config), when the system grants it.

    The kernel is compiled (or loaded) first and its time reported, so that no figure includes
    it.  ``reference_trials`` python-control runs (of batch trial 0's plant) and as many
    single-trial ``simulate`` runs are timed and their medians taken; the batch runs once
    untimed, then ``batch_repeats`` times on every core and on one core, interleaved, and the
    medians give the batch figures and the parallel speed-up.  Raises
    ``AssertionError`` if the python-control trial does not track (final error ≥ 0.5 mm): a
    broken reference would make the ratio void.
    """
    if n_trials < 1:
        raise ParameterError(f"n_trials: {n_trials} must be >= 1")
    if reference_trials < 1:
        raise ParameterError(f"reference_trials: {reference_trials} must be >= 1")
    if batch_repeats < 1:
        raise ParameterError(f"batch_repeats: {batch_repeats} must be >= 1")

    warmup_s = warm_up().seconds
    workers = available_workers()
    batch = simulate(scenario, controller, n_trials, seed)  # also the first touch of the thread pool
    if not batch.success:
        raise RuntimeError(f"core bench: the batch simulation failed: {batch.message}")
    # Every core against one core, interleaved and repeated, the medians compared: timed once
    # each, in a row, the pair read 1.39-1.59x on a host where interleaved medians read 1.87x (a
    # first parallel call after the warm-up, and whatever else the shared host did that second).
    parallel_s: list[float] = []
    single_core_s: list[float] = []
    for _ in range(batch_repeats):
        for workers_used, times in ((None, parallel_s), (1, single_core_s)):
            t0 = time.perf_counter()
            simulate(scenario, controller, n_trials, seed, workers=workers_used)
            times.append(time.perf_counter() - t0)
    batch_wall_s = statistics.median(parallel_s)
    one_core_s = statistics.median(single_core_s)

    # The reference uses exactly batch trial 0's plant, so both solve the same problem.
    truth0 = batch.truth.trial(0)
    runs = [python_control_reference(scenario, controller, truth0) for _ in range(reference_trials)]
    reference_s = statistics.median(run[0] for run in runs)
    final_error_mm = max(run[1] for run in runs)
    assert final_error_mm < REFERENCE_MAX_FINAL_ERROR_MM, (
        f"core bench: the python-control reference ended {final_error_mm:.3g} mm from the target "
        f"(limit {REFERENCE_MAX_FINAL_ERROR_MM} mm); its closed loop is broken, so the speed-up "
        "against it would mean nothing"
    )
    deviation_mm = same_loop_deviation(scenario, controller, truth0)

    with realtime(realtime_priority) as timed_realtime:
        step_p50, step_p99 = time_controller_step(scenario, controller, step_repetitions)
        plant_p50, plant_p99, read_p50, read_p99 = time_sim_hal(scenario, seed, step_repetitions)

    singles = []
    for _ in range(reference_trials):
        t0 = time.perf_counter()
        simulate(scenario, controller, 1, seed)
        singles.append(time.perf_counter() - t0)
    single_s = statistics.median(singles)

    period_us = scenario.sample_period_s * 1e6
    observe_s = scenario.n_samples * scenario.sample_period_s
    batch_per_trial_s = batch_wall_s / n_trials
    result = CoreBenchResult(
        n_trials=n_trials,
        batch_wall_s=batch_wall_s,
        batch_per_trial_ms=batch_per_trial_s * 1e3,
        python_control_per_trial_ms=reference_s * 1e3,
        speedup_vs_python_control=reference_s / batch_per_trial_s,
        step_us_p50=step_p50,
        step_us_p99=step_p99,
        step_share_of_period=step_p50 / period_us,
        single_trial_realtime_factor=observe_s / single_s,
        batch_realtime_factor_per_trial=n_trials * observe_s / batch_wall_s,
        python_control_final_error_mm=final_error_mm,
        sample_period_s=scenario.sample_period_s,
        observe_s=observe_s,
        workers=workers,
        batch_one_core_wall_s=one_core_s,
        parallel_speedup=one_core_s / batch_wall_s,
        single_trial_ms=single_s * 1e3,
        single_trial_speedup_vs_python_control=reference_s / single_s,
        step_p99_share_of_period=step_p99 / period_us,
        plant_step_us_p50=plant_p50,
        plant_step_us_p99=plant_p99,
        plant_step_p99_share_of_period=plant_p99 / period_us,
        hal_read_us_p50=read_p50,
        hal_read_us_p99=read_p99,
        reference_deviation_mm=deviation_mm,
        kernel_warmup_s=warmup_s,
        step_timed_realtime=timed_realtime,
    )
    return replace(result, failed=tuple(name for name, ok in checks(result) if not ok))


def checks(r: CoreBenchResult) -> list[tuple[str, bool]]:
    """Each target of the benchmark and whether ``r`` met it; the names ``format_core_bench`` prints."""
    out = [
        ("python-control final error", r.python_control_final_error_mm < REFERENCE_MAX_FINAL_ERROR_MM),
        ("same loop as python-control", r.reference_deviation_mm <= r.reference_tolerance_mm),
        ("batch speed-up vs python-control", r.speedup_vs_python_control >= TARGET_SPEEDUP),
        ("single trial speed-up vs python-control", r.single_trial_speedup_vs_python_control >= TARGET_SINGLE_SPEEDUP),
        ("period step p50 share", r.step_share_of_period <= TARGET_STEP_SHARE),
        ("period step p99 share", r.step_p99_share_of_period <= TARGET_STEP_P99_SHARE),
        ("sim HAL plant step p99 share", r.plant_step_p99_share_of_period <= TARGET_PLANT_P99_SHARE),
        ("real-time factor, batch", r.batch_realtime_factor_per_trial >= TARGET_REALTIME),
    ]
    if r.workers >= 2:
        out.append(("parallel batch vs one core", r.parallel_speedup >= TARGET_PARALLEL))
    return out


def _verdict(ok: bool) -> str:
    return "pass" if ok else "FAIL"


def format_core_bench(result: CoreBenchResult) -> str:
    """A plain-text table of the figures, with each target and whether it was met."""
    r = result
    met = dict(checks(r))
    period_us = r.sample_period_s * 1e6

    def verdict(name: str) -> str:
        return "" if name not in met else _verdict(met[name])

    def share(x: float) -> str:
        return f"{100.0 * x:.2f} %"

    rows: list[tuple[str, str, str, str]] = [
        ("kernel compile or load (before timing)", f"{r.kernel_warmup_s:.2f} s", "", ""),
        (
            f"batch of {r.n_trials} trials × {r.observe_s:g} s (ARC), {r.workers} cores",
            f"{r.batch_wall_s:.3f} s",
            "",
            "",
        ),
        ("  per trial", f"{r.batch_per_trial_ms:.4f} ms", "", ""),
        ("  the same batch on one core", f"{r.batch_one_core_wall_s:.3f} s", "", ""),
        (
            "  parallel batch vs one core",
            f"{r.parallel_speedup:.2f}×",
            f">= {TARGET_PARALLEL:g}×" if r.workers >= 2 else "(one core)",
            verdict("parallel batch vs one core"),
        ),
        ("python-control, one trial (median)", f"{r.python_control_per_trial_ms:.1f} ms", "", ""),
        (
            "  its final tracking error",
            f"{r.python_control_final_error_mm:.4f} mm",
            f"< {REFERENCE_MAX_FINAL_ERROR_MM:g} mm",
            verdict("python-control final error"),
        ),
        (
            "  same loop as python-control (max |Δx|)",
            f"{r.reference_deviation_mm:.2g} mm",
            f"<= {r.reference_tolerance_mm:g} mm",
            verdict("same loop as python-control"),
        ),
        (
            "batch speed-up vs python-control",
            f"{r.speedup_vs_python_control:.0f}×",
            f">= {TARGET_SPEEDUP:g}×",
            verdict("batch speed-up vs python-control"),
        ),
        ("single trial (median)", f"{r.single_trial_ms:.2f} ms", "", ""),
        (
            "  single trial speed-up vs python-control",
            f"{r.single_trial_speedup_vs_python_control:.0f}×",
            f">= {TARGET_SINGLE_SPEEDUP:g}×",
            verdict("single trial speed-up vs python-control"),
        ),
        ("  real-time factor, single trial", f"{r.single_trial_realtime_factor:.0f}×", "", ""),
        (
            "real-time factor, batch, per trial",
            f"{r.batch_realtime_factor_per_trial:.0f}×",
            f">= {TARGET_REALTIME:g}×",
            verdict("real-time factor, batch"),
        ),
        (
            "period step (estimate + ARC), n=1, p50",
            f"{r.step_us_p50:.1f} µs",
            "(SCHED_FIFO, as the loop)" if r.step_timed_realtime else "(normal scheduling)",
            "",
        ),
        (
            f"  p50 share of the {period_us:g} µs period",
            share(r.step_share_of_period),
            f"<= {100.0 * TARGET_STEP_SHARE:g} %",
            verdict("period step p50 share"),
        ),
        ("period step, p99", f"{r.step_us_p99:.1f} µs", "", ""),
        (
            "  p99 share of the period",
            share(r.step_p99_share_of_period),
            f"<= {100.0 * TARGET_STEP_P99_SHARE:g} %",
            verdict("period step p99 share"),
        ),
        ("sim HAL plant step (write), p50", f"{r.plant_step_us_p50:.1f} µs", "", ""),
        ("sim HAL plant step (write), p99", f"{r.plant_step_us_p99:.1f} µs", "", ""),
        (
            "  p99 share of the period",
            share(r.plant_step_p99_share_of_period),
            f"<= {100.0 * TARGET_PLANT_P99_SHARE:g} %",
            verdict("sim HAL plant step p99 share"),
        ),
        ("sim HAL read, p50 / p99", f"{r.hal_read_us_p50:.1f} / {r.hal_read_us_p99:.1f} µs", "", ""),
    ]
    header = ("figure", "value", "target", "")
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(4)]

    def line(cells: tuple[str, str, str, str]) -> str:
        # Names and verdicts read best left-aligned, numbers and targets right-aligned.
        padded = (
            cell.ljust(w) if i in (0, 3) else cell.rjust(w)
            for i, (cell, w) in enumerate(zip(cells, widths, strict=True))
        )
        return "  ".join(padded).rstrip()

    rule = "-" * len(line(("x" * widths[0], "x" * widths[1], "x" * widths[2], "x" * widths[3])))
    out = [line(header), rule, *(line(row) for row in rows), rule]
    out.append(
        "python-control models the plant's θ1, θ2, load changes and disturbance, smooth Coulomb friction and the "
        "controller on the true state; not quantisation, stiction, Stribeck friction, the estimator or the "
        "1 kHz zero-order hold"
    )
    out.append("all targets met" if not r.failed else f"FAILED: {', '.join(r.failed)}")
    return "\n".join(out)
