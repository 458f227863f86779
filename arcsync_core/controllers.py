"""The three controllers, with one step interface (arc-math.md).

Errors, per axis i, with ē the mean tracking error over the axes:

    e_i  = x_d,i - x_i                   es_i = e_i - ē
    Z_i  = ė_i + kp_i e_i + ks_i es_i     α_i  = ẍ_d + kp_i ė_i + ks_i ės_i

es is taken on tracking errors: with one reference for all axes it is the paper's x̄ - x_i; with
different references (targets 40 / 60 / 80 mm) it asks the axes to be equally late rather than
pulling them toward each other's positions.

- :class:`PidController`: independent PID per axis on e (the baseline an engineer tries first),
  with an optional cross-coupling gain on es (0 by default: no coupling).
- :class:`AdaptiveController` with ``robust=False, projection=False`` is AC (paper eq. 8/12):
  v = θ̂1 α + θ̂2 ẋ + d̂ + K Z,  dθ̂/dt = γ ⊙ Z φ,  φ = (α, ẋ, 1).
- The same class with ``robust=True, projection=True`` is ARC (eq. 13-20): the robust term
  vs = h Z / 4 with h = Σ_j θM_j² φ_j² / ε_j, and the update projected into the box.

Which controllers exist, their gains (units, bounds), config sections and builders are declared
once in :mod:`arcsync_core.registry` (one module and one line each); the classes here hold the
numerics.  Every controller is a frozen parameter object with ``init(position_mm)`` and a pure
``step(state, measurement, reference, dt_s) -> (command_v, state)``; arrays have trials first
and axes last, shape ``(n, 3)``, so one implementation runs a batch of trials and the live
loop's single trial.  Estimates are shaped ``(n, 3, 3)``: trial, axis, parameter (θ1, θ2, d).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError
from arcsync_core.gain_ranges import ARC_RANGES, PARAMETER_NAMES, PID_RANGES, GainRange, PerParameter
from arcsync_core.kernel.controller_kernel import (
    COUPLING,
    GAMMA,
    KD,
    KI,
    KP,
    KS,
    N_PARAMS,
    ROBUST,
    THETA_MAX,
    THETA_MIN,
    K,
    adaptive_batch,
    pid_batch,
)
from arcsync_core.kernel.types import is_vector, trial_rows

FloatArray = NDArray[np.float64]
ControllerKind = str
"""A registered controller's name (``pid``, ``ac``, ``arc``, ...): see :mod:`arcsync_core.registry`,
which lists them; the REST and config layers turn that list into their enumerations."""


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the controller sees: measured position [mm] and estimated velocity [mm/s], (n, 3)."""

    position_mm: FloatArray
    velocity_mm_s: FloatArray


@dataclass(frozen=True, slots=True)
class Reference:
    """The desired motion at this sample: position [mm], velocity [mm/s], acceleration [mm/s²].

    Each shape ``(3,)`` (all trials follow the same reference) or ``(n, 3)``.
    """

    position_mm: FloatArray
    velocity_mm_s: FloatArray
    acceleration_mm_s2: FloatArray


@dataclass(frozen=True)
class ErrorTerms:
    """Tracking and synchronisation errors and their rates, shape ``(n, 3)`` each."""

    tracking_mm: FloatArray
    tracking_rate_mm_s: FloatArray
    sync_mm: FloatArray
    sync_rate_mm_s: FloatArray


def sync_error(tracking_mm: FloatArray) -> FloatArray:
    """The synchronisation error es_i = e_i - ē from tracking errors (..., 3), same shape.

    Taken on tracking errors, not positions: with one reference for every axis it equals the
    paper's x̄ - x_i, and with different references (targets 40 / 60 / 80 mm, or offsets) it still
    asks only that the axes be equally late, where x̄ - x_i would pull them toward each other.
    """
    return tracking_mm - axis_mean(tracking_mm)


def axis_mean(values: FloatArray) -> FloatArray:
    """The mean over the three axes, kept as a trailing axis of length 1: shape (n, 1).

    Written out because numpy's reduction over a length-3 last axis costs ~10× more.
    """
    return (values[..., 0:1] + values[..., 1:2] + values[..., 2:3]) * (1.0 / 3.0)


def error_terms(measurement: Measurement, reference: Reference) -> ErrorTerms:
    """e, ė, es, ės from a measurement and the reference (cross-coupling through the mean
    tracking error: es = e - ē, see :func:`sync_error`)."""
    x = measurement.position_mm
    v = measurement.velocity_mm_s
    e = reference.position_mm - x
    de = reference.velocity_mm_s - v
    return ErrorTerms(e, de, sync_error(e), sync_error(de))


def _frozen(arr: FloatArray) -> FloatArray:
    out = arr.copy()
    out.setflags(write=False)
    return out


def _vector(name: str, value: object, rng: GainRange) -> FloatArray:
    """A per-axis array of shape (3,) inside ``rng``; a scalar is shared by every axis."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(3, float(arr))
    if arr.shape != (3,):
        raise ParameterError(f"{name}: expected 3 values (one per axis), got shape {arr.shape}")
    for axis in range(3):
        rng.check(f"{name}[{axis}] (axis {axis})", float(arr[axis]))
    return _frozen(arr)


def _matrix(name: str, value: object, ranges: PerParameter) -> FloatArray:
    """A per-axis, per-parameter array of shape (3, 3), each column inside its range; a (3,)
    input is shared by every axis."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape == (3,):
        arr = np.broadcast_to(arr, (3, 3))
    if arr.shape != (3, 3):
        raise ParameterError(f"{name}: expected shape (3 axes, 3 parameters), got {arr.shape}")
    for axis in range(3):
        for j, pname in enumerate(PARAMETER_NAMES):
            ranges[j].check(f"{name}[{axis}].{pname} (axis {axis})", float(arr[axis, j]))
    return _frozen(arr)


class Controller(Protocol):
    """The step interface every controller offers."""

    kind: ControllerKind
    command_limit_v: float

    def init(self, position_mm: FloatArray) -> ControllerState: ...

    def step(
        self, state: ControllerState, measurement: Measurement, reference: Reference, dt_s: float
    ) -> tuple[FloatArray, ControllerState]: ...


@dataclass(frozen=True, slots=True)
class PidState:
    """The integral of tracking error [mm·s], shape ``(n, 3)``."""

    integral_mm_s: FloatArray


@dataclass(frozen=True, slots=True)
class AdaptiveState:
    """The parameter estimates θ̂ = (θ̂1, θ̂2, d̂) per axis, shape ``(n, 3, 3)``."""

    estimates: FloatArray


ControllerState = PidState | AdaptiveState


@dataclass(frozen=True)
class PidController:
    """Independent PID per axis: v = kp e + ki ∫e + kd ė (+ ks es, off by default).

    Gains: ``kp_v_mm`` [V/mm], ``ki_v_mm_s`` [V/(mm·s)], ``kd_v_s_mm`` [V·s/mm],
    ``ks_v_mm`` [V/mm] on the synchronisation error.  The integral stops while the command is
    saturated in the direction that would wind it up further.
    """

    kp_v_mm: FloatArray
    ki_v_mm_s: FloatArray
    kd_v_s_mm: FloatArray
    ks_v_mm: FloatArray = field(default_factory=lambda: np.zeros(3))
    command_limit_v: float = 10.0
    kind: ControllerKind = "pid"
    # The kernel's packed gains (N_PARAMS, 3): kp, ki, kd, ks rows.
    _gains: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name, rng in PID_RANGES.items():
            object.__setattr__(self, name, _vector(f"pid.{name}", getattr(self, name), rng))
        if not (np.isfinite(self.command_limit_v) and self.command_limit_v > 0):
            raise ParameterError(f"command_limit_v: {self.command_limit_v} must be finite and > 0")
        packed = np.zeros((N_PARAMS, 3))
        packed[[KP, KI, KD, KS]] = np.stack([self.kp_v_mm, self.ki_v_mm_s, self.kd_v_s_mm, self.ks_v_mm])
        object.__setattr__(self, "_gains", packed)

    def kernel_params(self) -> FloatArray:
        """The gains as the compiled kernel takes them, (N_PARAMS, 3) per axis
        (:mod:`arcsync_core.kernel.controller_kernel`)."""
        return self._gains

    def init(self, position_mm: FloatArray) -> PidState:
        return PidState(np.zeros(np.shape(position_mm)))

    def step(
        self, state: ControllerState, measurement: Measurement, reference: Reference, dt_s: float
    ) -> tuple[FloatArray, PidState]:
        assert isinstance(state, PidState)
        x = np.asarray(measurement.position_mm, dtype=np.float64)
        v = np.asarray(measurement.velocity_mm_s, dtype=np.float64)
        command = np.empty(x.shape)
        integral = np.empty(x.shape)
        gains = (self._gains, self.command_limit_v, dt_s)
        xd, vd = reference.position_mm, reference.velocity_mm_s
        if is_vector(xd) and is_vector(vd):  # one reference for every trial: the live loop's case
            pid_batch(x, v, xd, vd, state.integral_mm_s, *gains, command, integral)
        else:
            for i, (xd_i, vd_i) in enumerate(trial_rows(x.shape[0], xd, vd)):
                t = slice(i, i + 1)
                pid_batch(x[t], v[t], xd_i, vd_i, state.integral_mm_s[t], *gains, command[t], integral[t])
        return command, PidState(integral)


@dataclass(frozen=True)
class AdaptiveController:
    """AC (``robust=False, projection=False``) or ARC (both True); see the module docstring.

    Per-axis (3,): ``kp_1_s`` [1/s], ``ks_1_s`` [1/s], ``k_v_s_mm`` [V·s/mm].
    Per axis and parameter (3, 3), columns (θ1 [V·s²/mm], θ2 [V·s/mm], d [V]):
    ``gamma`` (adaptation rates), ``theta_min``, ``theta_max`` (the box), ``theta0`` (initial
    estimates), ``epsilon`` (ARC's ε_j, in V·mm/s since Z·vs has those units).
    """

    kp_1_s: FloatArray
    ks_1_s: FloatArray
    k_v_s_mm: FloatArray
    gamma: FloatArray
    theta_min: FloatArray
    theta_max: FloatArray
    theta0: FloatArray
    epsilon: FloatArray
    robust: bool = True
    projection: bool = True
    command_limit_v: float = 10.0
    kind: ControllerKind = "arc"
    # Derived once in __post_init__ so the step does no slicing or re-derivation:
    # θM_j² / ε_j per regressor column (each (3,)) and kp + ks, for the numpy helpers (sliding,
    # robust_gain) the python-control reference uses; the step itself reads the packed _kernel.
    _robust_weight: tuple[FloatArray, FloatArray, FloatArray] = field(init=False, repr=False, compare=False)
    _kp_plus_ks: FloatArray = field(init=False, repr=False, compare=False)
    _coupling: FloatArray = field(init=False, repr=False, compare=False)
    _robust_quarter: tuple[FloatArray, FloatArray, FloatArray] = field(init=False, repr=False, compare=False)
    # The kernel's packed gains (N_PARAMS, 3): K, the robust weights, C, γ, the box.
    _kernel: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        name = self.kind
        # AC carries an ε too (unused without the robust term): it is checked against ARC's range.
        for gain, rng in ARC_RANGES.items():
            value = getattr(self, gain)
            checked = (
                _vector(f"{name}.{gain}", value, rng)
                if isinstance(rng, GainRange)
                else _matrix(f"{name}.{gain}", value, rng)
            )
            object.__setattr__(self, gain, checked)
        for axis in range(3):
            for j, pname in enumerate(PARAMETER_NAMES):
                lo, hi, x0 = self.theta_min[axis, j], self.theta_max[axis, j], self.theta0[axis, j]
                if lo > hi:
                    raise ParameterError(f"{name}.theta_min[{axis}].{pname}: {lo} is above theta_max {hi}")
                if not lo <= x0 <= hi:
                    raise ParameterError(f"{name}.theta0[{axis}].{pname}: {x0} is outside its box [{lo}, {hi}]")
            if self.theta_min[axis, 0] <= 0:
                raise ParameterError(f"{name}.theta_min[{axis}].theta1: {self.theta_min[axis, 0]} must be > 0")
        if not (np.isfinite(self.command_limit_v) and self.command_limit_v > 0):
            raise ParameterError(f"command_limit_v: {self.command_limit_v} must be finite and > 0")
        # Precomputed once: h = Σ_j (θM_j² / ε_j) φ_j².
        weight = (self.theta_max - self.theta_min) ** 2 / self.epsilon
        object.__setattr__(self, "_robust_weight", tuple(weight[:, j].copy() for j in range(3)))
        object.__setattr__(self, "_kp_plus_ks", self.kp_1_s + self.ks_1_s)
        # ks_j·ē − (kp_j + ks_j)·e_j for every axis j is e @ C with C[i, j] = ks_j/3 − δ_ij (kp_j + ks_j).
        coupling = np.full((3, 3), 1.0 / 3.0) * self.ks_1_s[None, :] - np.diag(self._kp_plus_ks)
        object.__setattr__(self, "_coupling", coupling)
        object.__setattr__(self, "_robust_quarter", tuple(0.25 * w for w in weight.T))
        packed = np.empty((N_PARAMS, 3))
        packed[K] = self.k_v_s_mm
        packed[ROBUST : ROBUST + 3] = np.stack(self._robust_quarter)
        packed[COUPLING : COUPLING + 3] = self._coupling
        packed[GAMMA : GAMMA + 3] = self.gamma.T
        packed[THETA_MIN : THETA_MIN + 3] = self.theta_min.T
        packed[THETA_MAX : THETA_MAX + 3] = self.theta_max.T
        object.__setattr__(self, "_kernel", packed)

    def kernel_params(self) -> FloatArray:
        """The gains as the compiled kernel takes them, (N_PARAMS, 3) per axis: K, the robust
        weights θM_j²/(4 ε_j), the coupling C, γ and the box (:mod:`arcsync_core.kernel.controller_kernel`)."""
        return self._kernel

    def init(self, position_mm: FloatArray) -> AdaptiveState:
        n = np.shape(position_mm)[0]
        return AdaptiveState(np.broadcast_to(self.theta0, (n, 3, 3)).copy())

    def sliding(self, measurement: Measurement, reference: Reference) -> tuple[FloatArray, FloatArray]:
        """(Z [mm/s], α [mm/s²]), each shape (n, 3).

        Expanded so that each is a handful of array operations (this runs every period): with
        C the coupling matrix, e @ C = ks ē - (kp + ks) e, so kp e + ks (e - ē) = -(e @ C) and
        Z = ẋ_d - ẋ + (x - x_d) @ C,  α = ẍ_d + (ẋ - ẋ_d) @ C.
        """
        coupling = self._coupling
        z = reference.velocity_mm_s - measurement.velocity_mm_s
        z += (measurement.position_mm - reference.position_mm) @ coupling
        alpha = reference.acceleration_mm_s2 + (measurement.velocity_mm_s - reference.velocity_mm_s) @ coupling
        return z, alpha

    def regressor(self, measurement: Measurement, reference: Reference) -> tuple[FloatArray, FloatArray]:
        """(Z, φ): the sliding variable [mm/s], shape (n, 3), and φ = (α, ẋ, 1), (n, 3, 3)."""
        z, alpha = self.sliding(measurement, reference)
        phi = np.stack((alpha, measurement.velocity_mm_s, np.ones_like(alpha)), axis=-1)
        return z, phi

    def robust_gain(self, alpha: FloatArray, velocity_mm_s: FloatArray) -> FloatArray:
        """h of eq. (19) [V·s/mm], shape (n, 3): Σ_j θM_j² φ_j² / ε_j."""
        w_alpha, w_velocity, w_one = self._robust_weight
        return w_alpha * alpha * alpha + w_velocity * velocity_mm_s * velocity_mm_s + w_one

    def step(
        self, state: ControllerState, measurement: Measurement, reference: Reference, dt_s: float
    ) -> tuple[FloatArray, AdaptiveState]:
        assert isinstance(state, AdaptiveState)
        x = np.asarray(measurement.position_mm, dtype=np.float64)
        v = np.asarray(measurement.velocity_mm_s, dtype=np.float64)
        command = np.empty(x.shape)
        updated = np.empty(state.estimates.shape)
        gains = (self._kernel, self.robust, self.projection, self.command_limit_v, dt_s)
        xd, vd, ad = reference.position_mm, reference.velocity_mm_s, reference.acceleration_mm_s2
        if is_vector(xd) and is_vector(vd) and is_vector(ad):  # one reference for every trial: the loop's
            adaptive_batch(x, v, xd, vd, ad, state.estimates, *gains, command, updated)
        else:
            for i, (xd_i, vd_i, ad_i) in enumerate(trial_rows(x.shape[0], xd, vd, ad)):
                t = slice(i, i + 1)
                adaptive_batch(x[t], v[t], xd_i, vd_i, ad_i, state.estimates[t], *gains, command[t], updated[t])
        return command, AdaptiveState(updated)


def project_update(estimate: FloatArray, update: FloatArray, lower: FloatArray, upper: FloatArray) -> FloatArray:
    """Eq. (18) of the paper: zero the update where it pushes an estimate past its bound."""
    blocked = ((estimate >= upper) & (update > 0)) | ((estimate <= lower) & (update < 0))
    return np.where(blocked, 0.0, update)


AnyController = PidController | AdaptiveController
