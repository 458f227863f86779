"""The core benchmark: how fast the batch simulator and the controller step are, side by side.

Four figures, all taken in the same call so that they share the machine's state at that
moment (the machine is shared and noisy, so the ratios are what count, not the absolute times):

1. **Batch** — wall time of one :func:`arcsync_core.simulate.simulate` of ``n_trials`` trials
   with the given ARC controller, and from it the wall time per trial [ms] and the per-trial
   real-time factor (simulated seconds per wall second).
2. **python-control reference** — the same closed loop, one trial, written as a continuous
   nonlinear system for ``control.nlsys`` and solved by ``control.input_output_response``
   over the scenario's time grid (true velocity, no quantisation, smooth Coulomb friction and
   no stiction; see :func:`python_control_reference`).  Its per-trial wall time [ms] divided
   by the batch's is the speed-up the batch formulation buys over the obvious way of simulating the loop.
3. **Controller step** — the wall time of one 3-axis ``controller.step`` for a single trial
   [µs], p50 and p99 over many calls, each as a share of the sample period.  The target is
   judged on the p50 (the step's cost); on this shared machine the p99 is mostly scheduler
   jitter, which the service benchmark's loop-period statistics measure as such.
4. **Single trial** — the real-time factor of ``simulate(..., n_trials=1)``: the batch code's
   fixed per-sample overhead, which a batch of one cannot spread over other trials.

The targets: speed-up ≥ 100×, step p50 ≤ 5 % of the period, batch real-time factor per trial
≥ 200×.  :func:`format_core_bench` prints each figure against its target.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
from numpy.typing import NDArray

from arcsync_core.controllers import (
    AdaptiveController,
    AdaptiveState,
    Measurement,
    Reference,
    project_update,
)
from arcsync_core.errors import ParameterError
from arcsync_core.plant import N_AXES, PlantTruth, disturbance_v, load_scales
from arcsync_core.simulate import Scenario, simulate

FloatArray = NDArray[np.float64]

TARGET_SPEEDUP = 100.0
"""The batch must beat the python-control reference by this factor per trial."""
TARGET_STEP_SHARE = 0.05
"""One controller step (its median cost) may use at most this share of the sample period."""
TARGET_REALTIME = 200.0
"""The batch must simulate at least this many trial-seconds per wall second."""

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
    |x_d − x| over the axes at the end of the reference trial [mm], the check that it tracked.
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
    friction = params["coulomb"] * np.tanh(vel / FRICTION_SMOOTHING_MM_S)
    drive = command - disturbance_v(scenario.plant, t)
    acc = (drive - theta2 * vel - friction) / theta1
    return np.concatenate((vel, acc, theta_rate.reshape(-1)))


def _closed_loop_output(t: float, xs: FloatArray, u: FloatArray, params: dict[str, Any]) -> FloatArray:
    """The three axes' positions [mm]."""
    return xs[0:N_AXES]


def python_control_reference(
    scenario: Scenario, controller: AdaptiveController, truth: PlantTruth
) -> tuple[float, float]:
    """Solve one trial of the closed loop with python-control; (wall time [s], final error [mm]).

    The system: per axis θ1 ẍ + θ2 ẋ + fc·tanh(ẋ / 0.5 mm/s) + w(t) = v, with v the
    controller's law on the true x and ẋ (no encoder, no DAC quantisation, no velocity
    estimator, no stiction or Stribeck friction: a smooth Coulomb term only) and the estimates
    following dθ̂/dt = γ ⊙ Z φ, projected at the box.  Load changes and the disturbance are
    kept, since they are continuous functions of time.  ``truth`` is one trial's plant, shape
    ``(1, 3)``.  The time grid is the scenario's samples plus the end point, 0 … ``observe_s``.
    Only ``input_output_response`` is timed; building the system is not part of a run.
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
    final_error = float(np.max(np.abs(desired_end - np.asarray(response.outputs)[:, -1])))
    return wall_s, final_error


def time_controller_step(
    scenario: Scenario, controller: AdaptiveController, repetitions: int = DEFAULT_STEP_REPETITIONS
) -> tuple[float, float]:
    """p50 and p99 [µs] of one 3-axis ``controller.step`` for a single trial.

    The inputs cycle through the scenario's reference with a small tracking error (0.05 mm
    behind, 0.5 mm/s slow) so the step sees the values it sees in a run, and the state is fed
    forward as in the live loop.  Each call is timed alone with ``perf_counter_ns``; the
    timer's own cost is left in, as the live loop pays it too.
    """
    if repetitions < 1:
        raise ParameterError(f"step_repetitions: {repetitions} must be >= 1")
    dt = scenario.sample_period_s
    times: FloatArray = np.arange(scenario.n_samples, dtype=np.float64) * dt
    xd, vd, ad = scenario.trajectory.sample(times)
    # Built before timing: constructing the inputs is the caller's cost, not the step's.
    refs = [Reference(xd[k], vd[k], ad[k]) for k in range(len(times))]
    meas = [Measurement(xd[k][None, :] - 0.05, vd[k][None, :] - 0.5) for k in range(len(times))]
    state: AdaptiveState = controller.init(meas[0].position_mm)
    n = len(refs)
    for k in range(_STEP_WARMUP):
        _, state = controller.step(state, meas[k % n], refs[k % n], dt)
    samples = np.empty(repetitions, dtype=np.int64)
    clock = time.perf_counter_ns
    step = controller.step
    for k in range(repetitions):
        m, r = meas[k % n], refs[k % n]
        t0 = clock()
        _, state = step(state, m, r, dt)
        samples[k] = clock() - t0
    p50, p99 = np.percentile(samples, [50.0, 99.0])
    return float(p50) / 1e3, float(p99) / 1e3


def run_core_bench(
    scenario: Scenario,
    controller: AdaptiveController,
    *,
    n_trials: int = 1000,
    seed: int = 0,
    reference_trials: int = 3,
    step_repetitions: int = DEFAULT_STEP_REPETITIONS,
) -> CoreBenchResult:
    """Measure the four figures of the module docstring in one go; see :class:`CoreBenchResult`.

    ``reference_trials`` python-control runs (of batch trial 0's plant) and as many single-trial
    ``simulate`` runs are timed and their medians taken; the batch runs once, as it is long
    enough to average out the noise by itself.  Raises ``AssertionError`` if the python-control
    trial does not track (final error ≥ 0.5 mm): a broken reference would make the ratio void.
    """
    if n_trials < 1:
        raise ParameterError(f"n_trials: {n_trials} must be >= 1")
    if reference_trials < 1:
        raise ParameterError(f"reference_trials: {reference_trials} must be >= 1")

    t0 = time.perf_counter()
    batch = simulate(scenario, controller, n_trials, seed)
    batch_wall_s = time.perf_counter() - t0
    if not batch.success:
        raise RuntimeError(f"core bench: the batch simulation failed: {batch.message}")

    # The reference uses exactly batch trial 0's plant, so both solve the same problem.
    truth0 = batch.truth.trial(0)
    runs = [python_control_reference(scenario, controller, truth0) for _ in range(reference_trials)]
    reference_s = statistics.median(wall for wall, _ in runs)
    final_error_mm = max(err for _, err in runs)
    assert final_error_mm < REFERENCE_MAX_FINAL_ERROR_MM, (
        f"core bench: the python-control reference ended {final_error_mm:.3g} mm from the target "
        f"(limit {REFERENCE_MAX_FINAL_ERROR_MM} mm); its closed loop is broken, so the speed-up "
        "against it would mean nothing"
    )

    step_p50, step_p99 = time_controller_step(scenario, controller, step_repetitions)

    singles = []
    for _ in range(reference_trials):
        t0 = time.perf_counter()
        simulate(scenario, controller, 1, seed)
        singles.append(time.perf_counter() - t0)
    single_s = statistics.median(singles)

    observe_s = scenario.n_samples * scenario.sample_period_s
    batch_per_trial_s = batch_wall_s / n_trials
    return CoreBenchResult(
        n_trials=n_trials,
        batch_wall_s=batch_wall_s,
        batch_per_trial_ms=batch_per_trial_s * 1e3,
        python_control_per_trial_ms=reference_s * 1e3,
        speedup_vs_python_control=reference_s / batch_per_trial_s,
        step_us_p50=step_p50,
        step_us_p99=step_p99,
        # The median is the step's cost; the p99 on a shared machine is mostly its interrupt
        # jitter, which the loop's own period statistics (the service benchmark) account for.
        step_share_of_period=step_p50 / (scenario.sample_period_s * 1e6),
        single_trial_realtime_factor=observe_s / single_s,
        batch_realtime_factor_per_trial=n_trials * observe_s / batch_wall_s,
        python_control_final_error_mm=final_error_mm,
        sample_period_s=scenario.sample_period_s,
        observe_s=observe_s,
    )


def _verdict(ok: bool) -> str:
    return "pass" if ok else "FAIL"


def format_core_bench(result: CoreBenchResult) -> str:
    """A plain-text table of the figures, with each target and whether it was met."""
    r = result
    reference_ok = r.python_control_final_error_mm < REFERENCE_MAX_FINAL_ERROR_MM
    period_us = r.sample_period_s * 1e6
    rows: list[tuple[str, str, str, str]] = [
        (f"batch of {r.n_trials} trials × {r.observe_s:g} s (ARC)", f"{r.batch_wall_s:.3f} s", "", ""),
        ("  per trial", f"{r.batch_per_trial_ms:.3f} ms", "", ""),
        ("python-control, one trial (median)", f"{r.python_control_per_trial_ms:.1f} ms", "", ""),
        (
            "  its final tracking error",
            f"{r.python_control_final_error_mm:.4f} mm",
            f"< {REFERENCE_MAX_FINAL_ERROR_MM:g} mm",
            _verdict(reference_ok),
        ),
        (
            "speed-up vs python-control",
            f"{r.speedup_vs_python_control:.0f}×",
            f">= {TARGET_SPEEDUP:g}×",
            _verdict(r.speedup_vs_python_control >= TARGET_SPEEDUP),
        ),
        ("controller step, n=1, p50", f"{r.step_us_p50:.1f} µs", "", ""),
        (
            f"  p50 share of the {period_us:g} µs period",
            f"{100.0 * r.step_share_of_period:.2f} %",
            f"<= {100.0 * TARGET_STEP_SHARE:g} %",
            _verdict(r.step_share_of_period <= TARGET_STEP_SHARE),
        ),
        ("controller step, n=1, p99", f"{r.step_us_p99:.1f} µs", "", ""),
        (f"  p99 share of the {period_us:g} µs period", f"{100.0 * r.step_us_p99 / period_us:.2f} %", "", ""),
        (
            "real-time factor, batch, per trial",
            f"{r.batch_realtime_factor_per_trial:.0f}×",
            f">= {TARGET_REALTIME:g}×",
            _verdict(r.batch_realtime_factor_per_trial >= TARGET_REALTIME),
        ),
        ("real-time factor, single trial", f"{r.single_trial_realtime_factor:.1f}×", "", ""),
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
    failed = [name for name, _, _, verdict in rows if verdict == "FAIL"]
    out.append("all targets met" if not failed else f"FAILED: {', '.join(n.strip() for n in failed)}")
    return "\n".join(out)
