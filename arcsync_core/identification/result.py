"""What a fit reports: per-axis estimates with their errors, the proposed parameter box, a JSON summary."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from arcsync_core.errors import ParameterError
from arcsync_core.identification.model import N_AXES, PARAMETERS, Z95, FloatArray, paper_constants


@dataclass(frozen=True)
class AxisFit:
    """One axis's estimates, with their covariance and how well the model explains the trace.

    ``covariance`` (4, 4) is over (θ1, θ2, f₊, f₋) in the units of :data:`PARAMETERS`; ``nrmse``
    is the RMS residual of the filtered command over its standard deviation (0: perfect);
    ``samples_used`` counts the kept windows, ``samples_positive``/``samples_negative`` by
    direction.
    """

    axis: int
    theta1_v_s2_mm: float
    theta2_v_s_mm: float
    coulomb_positive_v: float
    coulomb_negative_v: float
    covariance: FloatArray
    nrmse: float
    samples_used: int
    samples_positive: int
    samples_negative: int

    @property
    def estimates(self) -> FloatArray:
        """(θ1, θ2, f₊, f₋), shape (4,)."""
        return np.array([self.theta1_v_s2_mm, self.theta2_v_s_mm, self.coulomb_positive_v, self.coulomb_negative_v])

    @property
    def standard_errors(self) -> FloatArray:
        """Standard errors of :attr:`estimates`, shape (4,)."""
        out: FloatArray = np.sqrt(np.maximum(np.diag(self.covariance), 0.0))
        return out

    def confidence_interval(self, level_z: float = Z95) -> tuple[FloatArray, FloatArray]:
        """(low, high), each (4,): estimate ∓ ``level_z`` standard errors (default 95 %)."""
        se = self.standard_errors
        return self.estimates - level_z * se, self.estimates + level_z * se

    @property
    def k0_mm_v_s(self) -> float:
        """The paper's K0 = 1/θ2 [mm/(V·s)]."""
        return paper_constants(self.theta1_v_s2_mm, self.theta2_v_s_mm)[0]

    @property
    def tau_s(self) -> float:
        """The paper's τ = θ1/θ2 [s]."""
        return paper_constants(self.theta1_v_s2_mm, self.theta2_v_s_mm)[1]

    def paper_standard_errors(self) -> tuple[float, float]:
        """Standard errors of (K0, τ) to first order (the delta method on θ1, θ2's covariance)."""
        t1, t2 = self.theta1_v_s2_mm, self.theta2_v_s_mm
        cov = self.covariance[:2, :2]
        grad_k0 = np.array([0.0, -1.0 / t2**2])
        grad_tau = np.array([1.0 / t2, -t1 / t2**2])
        return (
            math.sqrt(max(float(grad_k0 @ cov @ grad_k0), 0.0)),
            math.sqrt(max(float(grad_tau @ cov @ grad_tau), 0.0)),
        )


@dataclass(frozen=True)
class ParameterBox:
    """A proposed box for the adaptive controllers, in their layout: axis × (θ1, θ2, d), (3, 3) each."""

    theta_min: FloatArray
    theta0: FloatArray
    theta_max: FloatArray


@dataclass(frozen=True)
class IdentificationResult:
    """The fit of every axis and the settings it was made with."""

    axes: tuple[AxisFit, ...]
    sample_period_s: float
    duration_s: float
    filter_half_width_s: float
    min_speed_mm_s: float
    command_limit_v: float

    def proposed_box(self, sigmas: float = 3.0, margin: float = 0.2) -> ParameterBox:
        """Each estimate widened by ``sigmas`` standard errors plus ``margin`` × |estimate|.

        θ1 and θ2 keep at least a tenth of their estimate as the lower bound (both must be > 0,
        the controllers refuse θ1min <= 0).  d's box spans [-f₋, f₊] widened the same way and
        always contains 0; it does not cover breakaway friction, which the fit excludes.
        """
        if not (math.isfinite(sigmas) and sigmas >= 0 and math.isfinite(margin) and margin >= 0):
            raise ParameterError(f"sigmas, margin: {sigmas}, {margin} must be finite and >= 0")
        lo = np.zeros((N_AXES, 3))
        hi = np.zeros((N_AXES, 3))
        x0 = np.zeros((N_AXES, 3))
        for fit in self.axes:
            est, se = fit.estimates, fit.standard_errors
            widen = sigmas * se + margin * np.abs(est)
            for j in (0, 1):
                lo[fit.axis, j] = max(est[j] - widen[j], 0.1 * est[j])
                hi[fit.axis, j] = est[j] + widen[j]
                x0[fit.axis, j] = est[j]
            lo[fit.axis, 2] = min(0.0, -(est[3] + widen[3]))
            hi[fit.axis, 2] = max(0.0, est[2] + widen[2])
        return ParameterBox(lo, x0, hi)

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures: settings, then per axis estimates, errors, intervals, K0, τ, box."""
        box = self.proposed_box()
        axes = []
        for fit in self.axes:
            low, high = fit.confidence_interval()
            se = fit.standard_errors
            k0_se, tau_se = fit.paper_standard_errors()
            entry: dict[str, Any] = {"axis": fit.axis}
            for j, name in enumerate(PARAMETERS):
                entry[name] = float(fit.estimates[j])
                entry[f"{name}_se"] = float(se[j])
                entry[f"{name}_ci95"] = [float(low[j]), float(high[j])]
            entry.update(
                {
                    "k0_mm_v_s": fit.k0_mm_v_s,
                    "k0_mm_v_s_se": k0_se,
                    "tau_s": fit.tau_s,
                    "tau_s_se": tau_se,
                    "nrmse": fit.nrmse,
                    "samples_used": fit.samples_used,
                    "samples_positive": fit.samples_positive,
                    "samples_negative": fit.samples_negative,
                    "box_min": box.theta_min[fit.axis].tolist(),
                    "box_max": box.theta_max[fit.axis].tolist(),
                }
            )
            axes.append(entry)
        return {
            "sample_period_s": self.sample_period_s,
            "duration_s": self.duration_s,
            "filter_half_width_s": self.filter_half_width_s,
            "min_speed_mm_s": self.min_speed_mm_s,
            "command_limit_v": self.command_limit_v,
            "box_columns": ["theta1_v_s2_mm", "theta2_v_s_mm", "d_v"],
            "axes": axes,
        }
