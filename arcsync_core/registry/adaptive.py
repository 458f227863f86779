"""AC and ARC as registry entries: one :class:`AdaptiveController`, ARC with the robust term
and the projection (``robust=True``), AC without."""

from __future__ import annotations

from typing import TYPE_CHECKING

from arcsync_core.gain_ranges import ADAPTIVE_RANGES, ARC_RANGES
from arcsync_core.registry.spec import ControllerInputs, ControllerSpec, Gain, Setting

if TYPE_CHECKING:
    from arcsync_core.controllers import AdaptiveController

# The console's labels of the per-axis gains (the matrices have none: REST only).
_SYMBOLS = {"kp_1_s": "kp", "ks_1_s": "ks", "k_v_s_mm": "k"}
AC_GAINS = tuple(Gain(name, rng, _SYMBOLS.get(name, "")) for name, rng in ADAPTIVE_RANGES.items())
ARC_GAINS = tuple(Gain(name, rng, _SYMBOLS.get(name, "")) for name, rng in ARC_RANGES.items())
AC_SETTINGS = (
    Setting("k_v_s_mm", "positive"),
    Setting("gamma_theta1", "non_negative"),
    Setting("gamma_theta2", "non_negative"),
    Setting("gamma_d", "non_negative"),
)
ARC_SETTINGS = (
    *AC_SETTINGS,
    Setting("epsilon_theta1", "positive"),
    Setting("epsilon_theta2", "positive"),
    Setting("epsilon_d", "positive"),
)


def _adaptive(inputs: ControllerInputs, kind: str, robust: bool) -> AdaptiveController:
    """The adaptive controller ``kind`` from the shared sync and estimates sections and its own
    K, γ (and, robust, ε) columns (θ1, θ2, d)."""
    # Imported here: declaring the controllers must not load numpy and the compiled kernel (see spec).
    import numpy as np

    from arcsync_core.controllers import AdaptiveController

    s = inputs.section
    gamma = np.stack([s["gamma_theta1"], s["gamma_theta2"], s["gamma_d"]], axis=-1)
    if robust:
        epsilon = np.stack([s["epsilon_theta1"], s["epsilon_theta2"], s["epsilon_d"]], axis=-1)
    else:
        epsilon = np.ones((3, 3))  # unused: AC has no robust term
    return AdaptiveController(
        inputs.kp_1_s,
        inputs.ks_1_s,
        s["k_v_s_mm"],
        gamma,
        inputs.theta_min,
        inputs.theta_max,
        inputs.theta0,
        epsilon,
        robust=robust,
        projection=robust,
        command_limit_v=inputs.command_limit_v,
        kind=kind,
    )


def build_ac(inputs: ControllerInputs) -> AdaptiveController:
    """AC (paper eq. 8/12): no robust term, no projection."""
    return _adaptive(inputs, "ac", robust=False)


def build_arc(inputs: ControllerInputs) -> AdaptiveController:
    """ARC (eq. 13-20): the robust term and the projected update."""
    return _adaptive(inputs, "arc", robust=True)


AC = ControllerSpec("ac", AC_GAINS, AC_SETTINGS, build_ac, console_group="AC/ARC gains")
ARC = ControllerSpec("arc", ARC_GAINS, ARC_SETTINGS, build_arc, console_group="AC/ARC gains")
