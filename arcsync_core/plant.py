"""The paper's DC-motor axis: θ1 ẍ + θ2 ẋ + d = v per axis, with friction and quantisation.

Per axis (arc-math.md, eq. 3-4 of the paper):

    θ1 ẍ + θ2 ẋ + F(ẋ, v) + w(t) = v

with θ1 [V·s²/mm], θ2 [V·s/mm], F the Coulomb + Stribeck friction with stiction at rest and
w a bounded external disturbance.  The command passes a saturating, quantising DAC; the
position is read through a quantising encoder (optionally with noise before quantisation).

Integration: the sample period is cut into ``substeps`` intervals; in each the command and the
friction are held and the linear part is solved exactly (first-order lag in velocity), so the
only approximation is friction held over one sub-step.  A velocity zero crossing inside a
sub-step with a drive below breakaway sticks the axis, as Karnopp's model does.

Arrays: per-axis quantities have the axis last, trials first: shape ``(n_trials, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from arcsync_core.kernel.plant_kernel import STRIBECK_NEGLIGIBLE, dac_batch, plant_step_batch

FloatArray = NDArray[np.float64]
N_AXES = 3


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ParameterError(message)


def _axis_vector(name: str, value: object, *, positive: bool = False) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(N_AXES, float(arr))
    _check(arr.shape == (N_AXES,), f"{name}: expected {N_AXES} values (one per axis), got shape {arr.shape}")
    _check(bool(np.all(np.isfinite(arr))), f"{name}: {arr.tolist()} must be finite")
    if positive:
        _check(bool(np.all(arr > 0)), f"{name}: {arr.tolist()} must be > 0")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class LoadChange:
    """A change of one axis's load during a run: θ1 and θ2 scale from 1 to the given factors.

    The change starts at ``time_s`` and ramps linearly over ``ramp_s`` (0 means a step).
    """

    axis: int
    time_s: float
    theta1_scale: float = 1.0
    theta2_scale: float = 1.0
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        _check(0 <= self.axis < N_AXES, f"load_change.axis: {self.axis} must be in [0, {N_AXES - 1}]")
        for name in ("time_s", "theta1_scale", "theta2_scale", "ramp_s"):
            value = getattr(self, name)
            _check(bool(np.isfinite(value)), f"load_change.{name}: {value} must be finite")
        _check(self.time_s >= 0, f"load_change.time_s: {self.time_s} must be >= 0")
        _check(self.theta1_scale > 0, f"load_change.theta1_scale: {self.theta1_scale} must be > 0")
        _check(self.theta2_scale > 0, f"load_change.theta2_scale: {self.theta2_scale} must be > 0")
        _check(self.ramp_s >= 0, f"load_change.ramp_s: {self.ramp_s} must be >= 0")

    def fraction(self, t_s: float) -> float:
        """How far the change has gone at ``t_s``: 0 before it, 1 once complete."""
        if t_s < self.time_s:
            return 0.0
        if self.ramp_s == 0.0:
            return 1.0
        return min(1.0, (t_s - self.time_s) / self.ramp_s)


@dataclass(frozen=True)
class PlantParams:
    """Everything that defines the simulated axes and how trials draw their true parameters.

    ``theta*_nominal`` are per axis, already including each axis's load.  Each trial draws
    θ1 and θ2 uniformly in ``theta_draw_range`` × nominal and Coulomb friction uniformly in
    ``coulomb_range_v``.
    """

    theta1_nominal_v_s2_mm: FloatArray
    theta2_nominal_v_s_mm: FloatArray
    theta_draw_range: tuple[float, float] = (0.7, 1.4)
    coulomb_range_v: tuple[float, float] = (0.1, 0.4)
    static_ratio: float = 1.4
    stribeck_velocity_mm_s: float = 2.0
    encoder_mm_per_count: float = 2 * np.pi * 10.0 / 4096
    command_limit_v: float = 10.0
    dac_bits: int = 12
    substeps: int = 10
    position_noise_mm: float = 0.0
    disturbance_amplitude_v: float = 0.0
    disturbance_frequency_hz: float = 0.0
    load_changes: tuple[LoadChange, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "theta1_nominal_v_s2_mm",
            _axis_vector("theta1_nominal_v_s2_mm", self.theta1_nominal_v_s2_mm, positive=True),
        )
        object.__setattr__(
            self,
            "theta2_nominal_v_s_mm",
            _axis_vector("theta2_nominal_v_s_mm", self.theta2_nominal_v_s_mm, positive=True),
        )
        lo, hi = self.theta_draw_range
        _check(0 < lo <= hi, f"theta_draw_range: {self.theta_draw_range} must satisfy 0 < low <= high")
        clo, chi = self.coulomb_range_v
        _check(0 <= clo <= chi, f"coulomb_range_v: {self.coulomb_range_v} must satisfy 0 <= low <= high")
        _check(self.static_ratio >= 1, f"static_ratio: {self.static_ratio} must be >= 1")
        _check(self.stribeck_velocity_mm_s > 0, f"stribeck_velocity_mm_s: {self.stribeck_velocity_mm_s} must be > 0")
        _check(self.encoder_mm_per_count >= 0, f"encoder_mm_per_count: {self.encoder_mm_per_count} must be >= 0")
        _check(self.command_limit_v > 0, f"command_limit_v: {self.command_limit_v} must be > 0")
        _check(0 <= self.dac_bits <= 32, f"dac_bits: {self.dac_bits} must be in [0, 32] (0: no quantisation)")
        _check(1 <= self.substeps <= 1000, f"substeps: {self.substeps} must be in [1, 1000]")
        _check(self.position_noise_mm >= 0, f"position_noise_mm: {self.position_noise_mm} must be >= 0")
        for name in ("disturbance_amplitude_v", "disturbance_frequency_hz"):
            value = getattr(self, name)
            _check(bool(np.isfinite(value)) and value >= 0, f"{name}: {value} must be finite and >= 0")

    @cached_property
    def kernel_constants(self) -> FloatArray:
        """What the compiled plant step reads of these parameters, packed (3,): sub-steps, the
        speed [mm/s] above which Stribeck friction is negligible, −1/v_s² [s²/mm²]."""
        return np.array(
            [
                float(self.substeps),
                STRIBECK_NEGLIGIBLE * self.stribeck_velocity_mm_s,
                -1.0 / self.stribeck_velocity_mm_s**2,
            ]
        )

    @property
    def dac_step_v(self) -> float:
        """One DAC step [V]; 0 when the DAC is not quantised."""
        if self.dac_bits == 0:
            return 0.0
        return float(2.0 * self.command_limit_v / 2**self.dac_bits)


@dataclass(frozen=True)
class PlantTruth:
    """The true parameters of each trial's axes, shape ``(n_trials, 3)`` each."""

    theta1_v_s2_mm: FloatArray
    theta2_v_s_mm: FloatArray
    coulomb_v: FloatArray
    static_v: FloatArray

    @property
    def n_trials(self) -> int:
        return int(self.theta1_v_s2_mm.shape[0])

    @cached_property
    def packed(self) -> FloatArray:
        """The four parameters per trial as the compiled kernel reads them, (n, 4, 3): θ1, θ2,
        Coulomb, static (a copy taken once: the arrays are not to be changed in place)."""
        return np.stack((self.theta1_v_s2_mm, self.theta2_v_s_mm, self.coulomb_v, self.static_v), axis=1)

    def trial(self, index: int) -> PlantTruth:
        """One trial's truth, still shaped ``(1, 3)``."""
        sl = slice(index, index + 1)
        return PlantTruth(
            self.theta1_v_s2_mm[sl].copy(),
            self.theta2_v_s_mm[sl].copy(),
            self.coulomb_v[sl].copy(),
            self.static_v[sl].copy(),
        )


def draw_plants(params: PlantParams, n_trials: int, rng: np.random.Generator) -> PlantTruth:
    """Draw ``n_trials`` true plants: θ1, θ2 scaled uniformly, Coulomb friction uniform."""
    _check(n_trials >= 1, f"n_trials: {n_trials} must be >= 1")
    lo, hi = params.theta_draw_range
    shape = (n_trials, N_AXES)
    theta1 = params.theta1_nominal_v_s2_mm * rng.uniform(lo, hi, shape)
    theta2 = params.theta2_nominal_v_s_mm * rng.uniform(lo, hi, shape)
    coulomb = rng.uniform(*params.coulomb_range_v, shape)
    return PlantTruth(theta1, theta2, coulomb, coulomb * params.static_ratio)


def trial_truth(params: PlantParams, seed: int, trial: int = 0, n_trials: int | None = None) -> PlantTruth:
    """The plant of trial ``trial`` of a ``simulate(..., n_trials, seed)`` run, shape ``(1, 3)``.

    ``simulate`` draws all its trials at once as ``draw_plants(params, n, default_rng(seed))``, and
    each parameter is drawn as one ``(n, 3)`` block, so which numbers trial ``trial`` gets depends
    on ``n``: pass the run's ``n_trials`` to get its plant (default ``trial + 1``).  The sim HAL and
    the emulated drives use this, so that both face the plant ``simulate`` would.
    """
    n = trial + 1 if n_trials is None else n_trials
    if not 0 <= trial < n:
        raise ParameterError(f"trial: {trial} must be in [0, {n - 1}] (n_trials {n})")
    return draw_plants(params, n, np.random.default_rng(seed)).trial(trial)


def nominal_truth(params: PlantParams, coulomb_v: float = 0.0) -> PlantTruth:
    """The nominal plant as a single trial (shape ``(1, 3)``), with a given Coulomb friction."""
    theta1 = params.theta1_nominal_v_s2_mm[None, :].copy()
    theta2 = params.theta2_nominal_v_s_mm[None, :].copy()
    coulomb = np.full((1, N_AXES), coulomb_v)
    return PlantTruth(theta1, theta2, coulomb, coulomb * params.static_ratio)


@dataclass
class PlantState:
    """True position [mm] and velocity [mm/s] of every axis, shape ``(n_trials, 3)``."""

    position_mm: FloatArray
    velocity_mm_s: FloatArray

    @classmethod
    def at_rest(cls, n_trials: int, position_mm: FloatArray | float = 0.0) -> PlantState:
        pos = np.broadcast_to(np.asarray(position_mm, dtype=np.float64), (n_trials, N_AXES)).copy()
        return cls(pos, np.zeros((n_trials, N_AXES)))


def load_scales(params: PlantParams, t_s: float) -> tuple[FloatArray, FloatArray]:
    """Per-axis multipliers of θ1 and θ2 at time ``t_s`` from the configured load changes, (3,)
    each (shared constants when there are none: do not write to them)."""
    if not params.load_changes:
        return _UNIT_SCALE, _UNIT_SCALE
    s1 = np.ones(N_AXES)
    s2 = np.ones(N_AXES)
    for change in params.load_changes:
        f = change.fraction(t_s)
        s1[change.axis] *= 1.0 + (change.theta1_scale - 1.0) * f
        s2[change.axis] *= 1.0 + (change.theta2_scale - 1.0) * f
    return s1, s2


def dac_output(params: PlantParams, command_v: FloatArray) -> FloatArray:
    """What the DAC puts out for a command: saturated to ±limit and quantised to its steps."""
    command = np.asarray(command_v, dtype=np.float64)
    out = np.empty(command.shape)
    dac_batch(command.reshape(-1, N_AXES), params.command_limit_v, params.dac_step_v, out.reshape(-1, N_AXES))
    return out


def encoder_read(params: PlantParams, position_mm: FloatArray, rng: np.random.Generator | None = None) -> FloatArray:
    """The encoder's reading [mm]: optional Gaussian noise, then truncation to whole counts."""
    x = position_mm
    if params.position_noise_mm > 0.0:
        if rng is None:
            raise ParameterError("encoder_read: position noise is configured but no rng was given")
        x = x + rng.normal(0.0, params.position_noise_mm, x.shape)
    q = params.encoder_mm_per_count
    if q == 0.0:
        return np.array(x, dtype=np.float64, copy=True)
    return np.floor(x / q) * q


def disturbance_v(params: PlantParams, t_s: float) -> FloatArray | float:
    """The bounded external disturbance w(t) [V] per axis (phase-shifted sines)."""
    if params.disturbance_amplitude_v == 0.0:
        return 0.0
    phase = 2.0 * np.pi * np.arange(N_AXES) / N_AXES
    out: FloatArray = params.disturbance_amplitude_v * np.sin(
        2.0 * np.pi * params.disturbance_frequency_hz * t_s + phase
    )
    return out


def plant_step(
    params: PlantParams,
    truth: PlantTruth,
    state: PlantState,
    drive_v: FloatArray,
    t_s: float,
    dt_s: float,
) -> PlantState:
    """Advance the true plant by one sample period holding the DAC output ``drive_v``.

    ``drive_v`` is what reaches the amplifier (after :func:`dac_output`), shape ``(n, 3)``.
    Returns the new state; the input state is not modified.

    The drive is constant over the sample, so an axis stuck below breakaway stays stuck for the
    whole sample, and an axis moving fast enough that Stribeck friction is negligible and whose
    velocity keeps its sign (the exact solution is monotone in time) sees constant Coulomb
    friction: both are solved exactly in one step.  Only the remaining axes (slow, reversing or
    breaking away) are integrated in ``substeps`` sub-steps.  The arithmetic is the compiled
    kernel's (:func:`arcsync_core.kernel.plant_kernel.plant_step_batch`).
    """
    s1, s2 = load_scales(params, t_s)
    disturbance = disturbance_v(params, t_s)
    x_next = np.empty_like(state.position_mm)
    v_next = np.empty_like(state.velocity_mm_s)
    plant_step_batch(
        state.position_mm,
        state.velocity_mm_s,
        np.asarray(drive_v, dtype=np.float64),
        _NO_DISTURBANCE if isinstance(disturbance, float) else disturbance,
        truth.packed,
        s1,
        s2,
        params.kernel_constants,
        dt_s,
        x_next,
        v_next,
    )
    return PlantState(x_next, v_next)


# Passed for "no disturbance" and "no load change" (the kernel reads, never writes them).
_NO_DISTURBANCE = np.zeros(N_AXES)
_UNIT_SCALE = np.ones(N_AXES)
