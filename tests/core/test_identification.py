"""System identification against known truth: drawn sim plants, closed loop on the excitation, fit.

The plants are the reference scenario's (configs/reference.yaml): each seed's draw is the sim
HAL's plant for that seed (``SimHal.from_seed``), with friction, stiction, a 12-bit DAC and a
4096-count encoder.  The loop runs in the order the machine runs it: read, estimate velocity,
controller step, write.  Targets: θ1, θ2 within 5 %, Coulomb friction within 0.05 V.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from arcsync_core.controllers import AdaptiveController, AnyController, Measurement, Reference
from arcsync_core.errors import ParameterError
from arcsync_core.estimators import VelocityEstimator
from arcsync_core.identification import (
    Excitation,
    IdentificationResult,
    design_excitation,
    fit_trace,
    from_paper_constants,
    paper_constants,
)
from arcsync_core.plant import PlantParams, PlantState, PlantTruth, dac_output, encoder_read, plant_step
from server.config import ArcsyncConfig
from server.config.building import build
from server.hal.sim import SimHal
from server.machine.trace import TRACE_COLUMNS
from tests.paths import REFERENCE, ROOT

REF = REFERENCE
SEEDS = (0, 1, 2, 3, 4, 5, 6, 7)
THETA_TOLERANCE = 0.05  # relative
COULOMB_TOLERANCE_V = 0.05

Trace = tuple[np.ndarray, np.ndarray, np.ndarray]
Batch = tuple[PlantTruth, Trace, Excitation]
HalRun = tuple[PlantTruth, Trace, np.ndarray, Excitation]


class Setup:
    """The reference config's plant, controllers, estimator and limits."""

    def __init__(self) -> None:
        cfg, scenario, controllers = build(REF)
        self.cfg: ArcsyncConfig = cfg
        self.plant: PlantParams = scenario.plant
        self.dt_s: float = scenario.sample_period_s
        self.estimator: VelocityEstimator = scenario.estimator
        self.pid: AnyController = controllers["pid"]
        arc = controllers["arc"]
        assert isinstance(arc, AdaptiveController)
        self.arc: AdaptiveController = arc

    def excitation(self, soft_min_mm: float | None = None, soft_max_mm: float | None = None) -> Excitation:
        s = self.cfg.safety
        lo = s.soft_min_mm if soft_min_mm is None else [soft_min_mm] * 3
        hi = s.soft_max_mm if soft_max_mm is None else [soft_max_mm] * 3
        return design_excitation(
            lo,
            hi,
            command_limit_v=self.plant.command_limit_v,
            theta1_max_v_s2_mm=self.arc.theta_max[:, 0],
            theta2_max_v_s_mm=self.arc.theta_max[:, 1],
            friction_max_v=self.arc.theta_max[:, 2],
            max_velocity_mm_s=s.max_velocity_mm_s,
            max_acceleration_mm_s2=s.max_acceleration_mm_s2,
        )


@pytest.fixture(scope="module")
def setup() -> Setup:
    return Setup()


def closed_loop_batch(
    setup: Setup, truth: PlantTruth, exc: Excitation, controller: AnyController, plant: PlantParams | None = None
) -> Trace:
    """All trials of ``truth`` at once on the excitation; (t (k,), measured (n, k, 3), command (n, k, 3)).

    ``plant`` replaces the reference plant (same encoder and DAC unless it changes them).
    """
    plant = setup.plant if plant is None else plant
    t, xd, vd, ad = exc.reference(setup.dt_s)
    n = truth.n_trials
    state = PlantState.at_rest(n, exc.start_mm)
    measured = encoder_read(plant, state.position_mm)
    est = setup.estimator.init(measured)
    ctrl = controller.init(measured)
    xs = np.zeros((n, t.size, 3))
    us = np.zeros((n, t.size, 3))
    for k in range(t.size):
        measured = encoder_read(plant, state.position_mm)
        velocity, est = setup.estimator.step(est, measured, setup.dt_s, ad[k])
        command, ctrl = controller.step(
            ctrl, Measurement(measured, velocity), Reference(xd[k], vd[k], ad[k]), setup.dt_s
        )
        xs[:, k], us[:, k] = measured, command
        state = plant_step(plant, truth, state, dac_output(plant, command), float(t[k]), setup.dt_s)
    return t, xs, us


def closed_loop_hal(
    setup: Setup, hal: SimHal, exc: Excitation, controller: AnyController, hold_s: float
) -> tuple[Trace, np.ndarray]:
    """One trial through the sim HAL, tick by tick as the machine runs it; also the true positions.

    The axes hold still for ``hold_s`` before and after the excitation, as a service trace would.
    """
    t = np.arange(round((exc.duration_s + 2 * hold_s) / setup.dt_s)) * setup.dt_s
    xd, vd, ad = exc.sample(t - hold_s)
    hal.enable()
    measured = hal.read(0)[None, :]
    est = setup.estimator.init(measured)
    ctrl = controller.init(measured)
    xs, us, true = np.zeros((t.size, 3)), np.zeros((t.size, 3)), np.zeros((t.size, 3))
    for k in range(t.size):
        measured = hal.read(k)[None, :]
        velocity, est = setup.estimator.step(est, measured, setup.dt_s, ad[k])
        command, ctrl = controller.step(
            ctrl, Measurement(measured, velocity), Reference(xd[k], vd[k], ad[k]), setup.dt_s
        )
        xs[k], us[k], true[k] = measured[0], command[0], hal.true_position_mm
        hal.write(k, command[0])
    return (t, xs, us), true


def stacked_truth(setup: Setup, seeds: tuple[int, ...]) -> PlantTruth:
    """The sim HAL's plant for each seed, one trial per seed."""
    truths = [SimHal.from_seed(setup.plant, setup.dt_s, seed).truth for seed in seeds]
    fields = ("theta1_v_s2_mm", "theta2_v_s_mm", "coulomb_v", "static_v")
    return PlantTruth(*(np.concatenate([getattr(tr, f) for tr in truths]) for f in fields))


@pytest.fixture(scope="module")
def batch(setup: Setup) -> Batch:
    """Every seed's plant on the excitation the reference config's soft limits allow, under PID."""
    exc = setup.excitation()
    truth = stacked_truth(setup, SEEDS)
    return truth, closed_loop_batch(setup, truth, exc, setup.pid), exc


@pytest.fixture(scope="module")
def hal_run(setup: Setup) -> HalRun:
    """Seed 42's plant through the sim HAL on a shorter excitation (0-40 mm), under PID, with holds."""
    exc = setup.excitation(0.0, 40.0)
    hal = SimHal.from_seed(setup.plant, setup.dt_s, 42, start_mm=exc.start_mm)
    trace, true = closed_loop_hal(setup, hal, exc, setup.pid, hold_s=0.5)
    return hal.truth, trace, true, exc


def assert_matches_truth(result: IdentificationResult, truth: PlantTruth, trial: int) -> None:
    for fit in result.axes:
        a = fit.axis
        th1, th2 = truth.theta1_v_s2_mm[trial, a], truth.theta2_v_s_mm[trial, a]
        fc = truth.coulomb_v[trial, a]
        where = f"trial {trial} axis {a}"
        assert abs(fit.theta1_v_s2_mm / th1 - 1) < THETA_TOLERANCE, (where, fit.theta1_v_s2_mm, th1)
        assert abs(fit.theta2_v_s_mm / th2 - 1) < THETA_TOLERANCE, (where, fit.theta2_v_s_mm, th2)
        assert abs(fit.coulomb_positive_v - fc) < COULOMB_TOLERANCE_V, (where, fit.coulomb_positive_v, fc)
        assert abs(fit.coulomb_negative_v - fc) < COULOMB_TOLERANCE_V, (where, fit.coulomb_negative_v, fc)


# --- accuracy against the truth ------------------------------------------------------------------


@pytest.mark.parametrize("index", range(len(SEEDS)), ids=[f"seed{s}" for s in SEEDS])
def test_fit_recovers_each_drawn_plant(batch: Batch, index: int) -> None:
    truth, (t, xs, us), _ = batch
    result = fit_trace(t, xs[index], us[index])
    assert_matches_truth(result, truth, index)
    box = result.proposed_box()
    for fit in result.axes:
        a = fit.axis
        # The proposed box holds the true plant and is one the adaptive controllers accept.
        assert 0 < box.theta_min[a, 0] < truth.theta1_v_s2_mm[index, a] < box.theta_max[a, 0]
        assert 0 < box.theta_min[a, 1] < truth.theta2_v_s_mm[index, a] < box.theta_max[a, 1]
        assert box.theta_min[a, 2] < -truth.coulomb_v[index, a] and truth.coulomb_v[index, a] < box.theta_max[a, 2]
        assert fit.nrmse < 0.05, fit.nrmse
        # Most of the trace is usable, and both directions about equally.
        assert fit.samples_used > 0.8 * t.size
        assert 0.8 < fit.samples_positive / fit.samples_negative < 1.25
        low, high = fit.confidence_interval()
        assert np.all(low < fit.estimates) and np.all(fit.estimates < high)


def test_the_proposed_box_builds_an_adaptive_controller(setup: Setup, batch: Batch) -> None:
    _, (t, xs, us), _ = batch
    box = fit_trace(t, xs[0], us[0]).proposed_box()
    arc = setup.arc
    # The controller validates its box (θ1min > 0, θ0 inside): building one is the check.
    tuned = AdaptiveController(
        arc.kp_1_s, arc.ks_1_s, arc.k_v_s_mm, arc.gamma, box.theta_min, box.theta_max, box.theta0, arc.epsilon
    )
    assert np.all(tuned.theta_max - tuned.theta_min > 0)


def test_fit_through_the_sim_hal(hal_run: HalRun) -> None:
    truth, (t, xs, us), _, _ = hal_run
    assert_matches_truth(fit_trace(t, xs, us), truth, 0)


def test_a_delay_of_one_period_is_accepted_from_float_time_stamps(hal_run: HalRun) -> None:
    """Time stamps k·Ts in floats have a median period a few ulps off Ts: a delay of exactly Ts
    (a CANopen drive's) must still be accepted, and anything clearly longer refused."""
    _, (t, xs, us), _, _ = hal_run
    ts = 1e-3
    stamps = np.arange(t.size) * (ts * (1 - 1e-12))
    fit_trace(stamps, xs, us, command_delay_s=ts)
    with pytest.raises(ParameterError, match=r"command_delay_s: 0.0011 must be in \[0, the sample period"):
        fit_trace(t, xs, us, command_delay_s=1.1e-3)


def test_fit_is_independent_of_the_controller(setup: Setup) -> None:
    """Under ARC (another command, another path) the same plants come out."""
    exc = setup.excitation(0.0, 40.0)
    truth = stacked_truth(setup, (3, 9))
    t, xs, us = closed_loop_batch(setup, truth, exc, setup.arc)
    for trial in range(truth.n_trials):
        assert_matches_truth(fit_trace(t, xs[trial], us[trial]), truth, trial)


def test_slow_motion_is_left_out_of_the_fit(setup: Setup) -> None:
    """A slow back-and-forth (1.4-14 mm/s): Stribeck friction and sticking at most speeds."""
    exc = Excitation(20.0, 14.0, 2.0, reversal_s=0.4, ripple_cycles=(3, 7, 11), ripple_depth=(0.3, 0.1, 0.05))
    truth = stacked_truth(setup, (0, 1))
    t, xs, us = closed_loop_batch(setup, truth, exc, setup.pid)
    _, v, _ = exc.sample(t)
    fast = int(np.count_nonzero(np.abs(v[:, 0]) >= 8.0))
    assert fast < 0.5 * t.size  # most of this trace is slow
    for trial in range(truth.n_trials):
        result = fit_trace(t, xs[trial], us[trial], min_speed_mm_s=8.0)
        assert all(fit.samples_used <= fast for fit in result.axes), ([f.samples_used for f in result.axes], fast)
        assert_matches_truth(result, truth, trial)


def test_saturated_samples_are_left_out_of_the_fit(setup: Setup) -> None:
    """Drives limited to 3.2 V while the controller logs up to 10 V: the plant got less than logged."""
    plant = dataclasses.replace(setup.plant, command_limit_v=3.2)
    truth = stacked_truth(setup, (0,))
    t, xs, us = closed_loop_batch(setup, truth, setup.excitation(0.0, 40.0), setup.pid, plant)
    saturated = np.mean(np.abs(us[0]) >= 3.2, axis=0)
    assert 0.02 < np.max(saturated) < 0.5  # enough to matter, not enough to refuse
    assert_matches_truth(fit_trace(t, xs[0], us[0], command_limit_v=3.2), truth, 0)


# --- the excitation ------------------------------------------------------------------------------


def test_excitation_stays_in_its_limits(setup: Setup, hal_run: HalRun) -> None:
    _, (t, _, us), true, exc = hal_run
    margin = 2.0
    lo, hi = exc.extent_mm()
    assert np.all(lo >= 0.0 + margin - 1e-9) and np.all(hi <= 40.0 - margin + 1e-9)
    # The axes followed it: the true positions stay inside the soft limits, the command below its limit.
    assert np.all(true > 0.0) and np.all(true < 40.0)
    assert np.max(np.abs(us)) < setup.plant.command_limit_v
    # Both directions, with room above the fit's speed threshold most of the time.
    _, v, _ = exc.sample(t)
    assert np.mean(v[:, 0] > 8.0) > 0.4 and np.mean(v[:, 0] < -8.0) > 0.4


def test_design_keeps_the_worst_plant_feed_forward_under_budget(setup: Setup) -> None:
    exc = setup.excitation()
    t = np.arange(0.0, exc.duration_s, 1e-4)
    _, v, a = exc.sample(t)
    box = setup.arc.theta_max
    worst = box[:, 0] * np.abs(a) + box[:, 1] * np.abs(v) + box[:, 2]
    assert np.max(worst) <= 0.7 * setup.plant.command_limit_v * (1 + 1e-6)
    s = setup.cfg.safety
    assert np.max(np.abs(v)) <= min(s.max_velocity_mm_s) and np.max(np.abs(a)) <= min(s.max_acceleration_mm_s2)
    lo, hi = exc.extent_mm()
    assert np.all(lo >= np.array(s.soft_min_mm) + 2.0 - 1e-9) and np.all(hi <= np.array(s.soft_max_mm) - 2.0 + 1e-9)


def test_excitation_is_smooth_and_returns_to_rest(setup: Setup) -> None:
    exc = setup.excitation(0.0, 40.0)
    dt = 1e-5
    t = np.arange(-0.01, exc.duration_s + 0.01, dt)
    x, v, a = exc.sample(t)
    # Velocity is the derivative of position and acceleration that of velocity, everywhere:
    # no jumps between the pieces.
    np.testing.assert_allclose(np.gradient(x[:, 0], dt)[1:-1], v[1:-1, 0], atol=1e-3)
    np.testing.assert_allclose(np.gradient(v[:, 0], dt)[1:-1], a[1:-1, 0], atol=0.5)
    np.testing.assert_allclose(x[0], exc.start_mm)
    np.testing.assert_allclose(x[-1], exc.start_mm, atol=1e-9)
    assert np.all(v[[0, -1]] == 0) and np.all(a[[0, -1]] == 0)
    lo, hi = exc.extent_mm()
    np.testing.assert_allclose(x.min(axis=0), lo, atol=1e-6)
    np.testing.assert_allclose(x.max(axis=0), hi, atol=1e-6)
    # The per-period arrays are the same reference.
    tk, xk, _, _ = exc.reference(1e-3)
    np.testing.assert_array_equal(xk[17], exc.sample(float(tk[17]))[0])


def test_design_refuses_a_range_too_small_to_move_in(setup: Setup) -> None:
    with pytest.raises(ParameterError, match=r"common range \[0, 4\] mm less a 2 mm margin"):
        setup.excitation(0.0, 4.0)
    with pytest.raises(ParameterError, match=r"allows only .* mm/s, whose slowest cruise"):
        setup.excitation(0.0, 8.0)


# --- the paper's constants -----------------------------------------------------------------------


def test_paper_constants_of_the_nominal_axis() -> None:
    # reference-scenario.md: nominal θ1 0.0025, θ2 0.05 give τ = 0.05 s and K0 = 20 mm/s per V.
    k0, tau = paper_constants(0.0025, 0.05)
    assert k0 == pytest.approx(20.0) and tau == pytest.approx(0.05)
    assert from_paper_constants(k0, tau) == pytest.approx((0.0025, 0.05))
    with pytest.raises(ParameterError, match="must both be > 0"):
        paper_constants(-0.0025, 0.05)


def test_paper_constants_of_a_fit_match_the_truth(batch: Batch) -> None:
    truth, (t, xs, us), _ = batch
    fit = fit_trace(t, xs[1], us[1]).axes[2]
    k0, tau = paper_constants(truth.theta1_v_s2_mm[1, 2], truth.theta2_v_s_mm[1, 2])
    assert fit.k0_mm_v_s == pytest.approx(k0, rel=0.05) and fit.tau_s == pytest.approx(tau, rel=0.05)
    k0_se, tau_se = fit.paper_standard_errors()
    assert 0 < k0_se < 0.05 * k0 and 0 < tau_se < 0.05 * tau


# --- bad traces ----------------------------------------------------------------------------------


def _edited(trace: Trace, edit: Callable[[np.ndarray, np.ndarray, np.ndarray], Trace]) -> Trace:
    t, xs, us = trace
    return edit(t.copy(), xs.copy(), us.copy())


def _saturate(t: np.ndarray, x: np.ndarray, u: np.ndarray) -> Trace:
    u[: int(0.6 * t.size), 1] = 10.0
    return t, x, u


def _freeze(t: np.ndarray, x: np.ndarray, u: np.ndarray) -> Trace:
    x[:, 2] = x[0, 2]
    return t, x, u


def _one_way(t: np.ndarray, x: np.ndarray, u: np.ndarray) -> Trace:
    x[:, 0] = 20.0 * t
    return t, x, u


def _nan(t: np.ndarray, x: np.ndarray, u: np.ndarray) -> Trace:
    x[100, 1] = np.nan
    return t, x, u


def _inf(t: np.ndarray, x: np.ndarray, u: np.ndarray) -> Trace:
    u[250, 0] = np.inf
    return t, x, u


def _uneven(t: np.ndarray, x: np.ndarray, u: np.ndarray) -> Trace:
    t[50:] += 0.0005
    return t, x, u


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t, x, u: (t[:500], x[:500], u[:500]), r"trace: 500 samples \(0.5 s\) is too short"),
        (_saturate, r"axis 1: the command is saturated at ±10 V in 60.0 % of the samples"),
        (_freeze, r"axis 2 never moves faster than min_speed_mm_s 8 mm/s: position spans 0 mm"),
        (_one_way, r"axis 0: only 0 usable samples moving in the negative direction"),
        (_nan, r"position_mm axis 1: 1 non-finite values, the first nan at sample 100"),
        (_inf, r"command_v axis 0: 1 non-finite values, the first inf at sample 250"),
        (_uneven, r"t_s: sampling must be uniform: period 0.0015 s at sample 50"),
        (lambda t, x, u: (t, x[:, :2], u), r"position_mm: expected shape \(\d+, 3\) \(samples, axes\), got \(\d+, 2\)"),
        (lambda t, x, u: (t, x, u[:-1]), r"command_v: expected shape \(\d+, 3\)"),
        (lambda t, x, u: (t[:, None], x, u), r"t_s: expected shape \(n,\)"),
    ],
    ids=[
        "too-short",
        "saturated",
        "never-moves",
        "one-direction",
        "nan",
        "inf",
        "uneven",
        "two-axes",
        "rows-mismatch",
        "t-2d",
    ],
)
def test_bad_traces_raise_naming_the_problem(
    hal_run: HalRun,
    edit: Callable[[np.ndarray, np.ndarray, np.ndarray], Trace],
    message: str,
) -> None:
    _, trace, _, _ = hal_run
    fit_trace(*trace)  # the unedited trace fits, so the edit is what fails
    with pytest.raises(ParameterError, match=message):
        fit_trace(*_edited(trace, edit))


# --- the CLI -------------------------------------------------------------------------------------


def arcsync(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=300, check=False
    )


def write_trace_csv(path: Path, trace: Trace, columns: tuple[str, ...] = TRACE_COLUMNS) -> None:
    """The service's trace CSV: every TRACE_COLUMNS column, floats exact to the bit."""
    t, xs, us = trace
    values: dict[str, Any] = {"t_s": t, "tick": np.arange(t.size)}
    for axis in range(3):
        values[f"measured_mm_{axis}"] = xs[:, axis]
        values[f"command_v_{axis}"] = us[:, axis]
    lines = [",".join(columns)]
    for k in range(t.size):
        lines.append(",".join(repr(float(values[c][k])) if c in values else "nan" for c in columns))
    path.write_text("\n".join(lines) + "\n")


def test_cli_round_trip_through_a_trace_csv(tmp_path: Path, hal_run: HalRun) -> None:
    truth, trace, _, _ = hal_run
    path = tmp_path / "trace.csv"
    write_trace_csv(path, trace)
    out = arcsync("identify", "--trace", str(path), "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    direct = fit_trace(*trace).summary()
    assert len(data["axes"]) == 3
    for got, want in zip(data["axes"], direct["axes"], strict=True):
        for key in ("theta1_v_s2_mm", "theta2_v_s_mm", "coulomb_positive_v", "coulomb_negative_v", "tau_s"):
            assert got[key] == pytest.approx(want[key], rel=1e-12), key
        a = got["axis"]
        assert got["theta1_v_s2_mm"] == pytest.approx(truth.theta1_v_s2_mm[0, a], rel=THETA_TOLERANCE)
        assert got["coulomb_negative_v"] == pytest.approx(truth.coulomb_v[0, a], abs=COULOMB_TOLERANCE_V)
        assert got["box_min"][0] > 0
    table = arcsync("identify", "--trace", str(path))
    assert table.returncode == 0, table.stderr
    assert "θ1 [V·s²/mm]" in table.stdout and "axis 2" in table.stdout and "box d [V]" in table.stdout
    # Four significant figures of axis 0's θ2 appear in the table.
    assert f"{data['axes'][0]['theta2_v_s_mm']:.4g}" in table.stdout


def test_cli_bad_files_exit_2_with_one_message(tmp_path: Path, hal_run: HalRun) -> None:
    _, trace, _, _ = hal_run
    short: Trace = (trace[0][:3000], trace[1][:3000], trace[2][:3000])
    missing = tmp_path / "missing.csv"
    write_trace_csv(missing, short, tuple(c for c in TRACE_COLUMNS if c != "command_v_2"))
    garbled = tmp_path / "garbled.csv"
    write_trace_csv(garbled, short)
    lines = garbled.read_text().splitlines()
    cells = lines[5].split(",")
    cells[TRACE_COLUMNS.index("measured_mm_1")] = "abc"
    lines[5] = ",".join(cells)
    garbled.write_text("\n".join(lines) + "\n")
    frozen = tmp_path / "frozen.csv"
    t, xs, us = (a.copy() for a in short)
    xs[:, 1] = 3.0
    write_trace_csv(frozen, (t, xs, us))
    cases = [
        (missing, "missing column(s) command_v_2"),
        (garbled, "row 6, column measured_mm_1: 'abc' is not a number"),
        (frozen, "axis 1 never moves"),
        (tmp_path / "absent.csv", "No such file or directory"),
    ]
    for path, message in cases:
        out = arcsync("identify", "--trace", str(path))
        assert out.returncode == 2, (path, out.stderr)
        assert message in out.stderr, (path, out.stderr)
        assert out.stderr.count("arcsync: error:") == 1 and out.stdout == ""


def test_cli_refuses_a_bad_flag() -> None:
    out = arcsync("identify", "--trace", "x.csv", "--min-speed", "nan")
    assert out.returncode == 2
    assert "--min-speed: nan must be in" in out.stderr
