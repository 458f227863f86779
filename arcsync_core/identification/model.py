"""The identified model's parameters and the paper's constants of the same axis (see the package docstring)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from arcsync_core.errors import ParameterError

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
N_AXES = 3
PARAMETERS = ("theta1_v_s2_mm", "theta2_v_s_mm", "coulomb_positive_v", "coulomb_negative_v")
# Two-sided 95 % quantile of the normal distribution: the HAC errors are asymptotic anyway.
Z95 = 1.959963984540054


def paper_constants(theta1_v_s2_mm: float, theta2_v_s_mm: float) -> tuple[float, float]:
    """(K0 [mm/(V·s)], τ [s]) of the paper's eq. (1), K0/(s(τs+1)), from θ1 and θ2 (both > 0)."""
    if not (theta1_v_s2_mm > 0 and theta2_v_s_mm > 0):
        raise ParameterError(f"theta1, theta2: {theta1_v_s2_mm}, {theta2_v_s_mm} must both be > 0")
    return 1.0 / theta2_v_s_mm, theta1_v_s2_mm / theta2_v_s_mm


def from_paper_constants(k0_mm_v_s: float, tau_s: float) -> tuple[float, float]:
    """(θ1 [V·s²/mm], θ2 [V·s/mm]) from the paper's K0 [mm/(V·s)] and τ [s]: θ1 = τ/K0, θ2 = 1/K0."""
    if not (k0_mm_v_s > 0 and tau_s > 0):
        raise ParameterError(f"k0, tau: {k0_mm_v_s}, {tau_s} must both be > 0")
    return tau_s / k0_mm_v_s, 1.0 / k0_mm_v_s
