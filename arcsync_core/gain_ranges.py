"""The controllers' gain ranges: every gain's unit and bounds, declared apart from the numerics.

Who reads them: the controllers (:mod:`arcsync_core.controllers`) check a gain against its range
when one is built; the registry (:mod:`arcsync_core.registry`) publishes them for the config, the
REST API and the console.  Standard library only, on purpose: the registry, and through it
``server.config``'s loader, declares every controller from here without importing the compiled
kernel behind the controllers (numba's import alone took ~0.6 s of ``serve``'s start-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from arcsync_core.errors import ParameterError

PARAMETER_NAMES = ("theta1", "theta2", "d")
"""The estimated parameters' names, in the column order of every (3 axes, 3 parameters) gain."""
PARAMETER_UNITS = ("V·s²/mm", "V·s/mm", "V")
"""Their units, in the same order: θ1 (inertia), θ2 (viscous friction), d (lumped disturbance)."""


@dataclass(frozen=True)
class GainRange:
    """The values a gain may take: ``minimum <= x <= maximum`` in ``unit`` (NaN and inf never)."""

    unit: str
    minimum: float
    maximum: float

    def check(self, where: str, x: float) -> None:
        """Raise :class:`ParameterError` naming ``where`` (gain and axis), the value, the bound and the unit."""
        span = f"[{self.minimum:g}, {self.maximum:g}] {self.unit}"
        if not math.isfinite(x):
            raise ParameterError(f"{where}: {x} is not a finite number; it must be in {span}")
        if x < self.minimum:
            raise ParameterError(
                f"{where}: {x:g} {self.unit} is below its bound {self.minimum:g} {self.unit} (range {span})"
            )
        if x > self.maximum:
            raise ParameterError(
                f"{where}: {x:g} {self.unit} is above its bound {self.maximum:g} {self.unit} (range {span})"
            )

    def public(self) -> dict[str, Any]:
        return {"unit": self.unit, "min": self.minimum, "max": self.maximum}


PerParameter = tuple[GainRange, GainRange, GainRange]
"""Ranges of a (3 axes, 3 parameters) gain, one per parameter column (θ1, θ2, d): their units differ."""

# The ranges, for the plant family of the configs (θ1 ≈ 0.0025 V·s²/mm, θ2 ≈ 0.05 V·s/mm,
# |d| ≲ 1 V, a 10 V command, a 15 µm encoder count, a 1 kHz loop).  Each is wide enough for any
# tuning of such a stage (≥ 30× around the reference values) and tight enough that nothing
# absurd passes: the upper bounds are where one encoder count or a few mm/s of velocity noise
# alone would swing the command across its whole range, or an estimate would cross its box in
# a few periods; the lower bounds keep divisors (ε, θ1) away from zero.
PID_RANGES: dict[str, GainRange] = {
    # 1000 V/mm saturates 10 V at 10 µm, less than one encoder count: a relay, not a gain.
    "kp_v_mm": GainRange("V/mm", 0.0, 1000.0),
    # An integral corner ki/kp up to 100 rad/s at the largest kp.
    "ki_v_mm_s": GainRange("V/(mm·s)", 0.0, 100_000.0),
    # 10 V·s/mm turns 1 mm/s of velocity noise into the whole command.
    "kd_v_s_mm": GainRange("V·s/mm", 0.0, 10.0),
    "ks_v_mm": GainRange("V/mm", 0.0, 1000.0),
}
THETA_RANGES: PerParameter = (
    # θ1 (inertia): 1/250 to 100 × the nominal 0.0025 (10 V → 1e6 … 40 mm/s²); never 0 (a divisor).
    GainRange("V·s²/mm", 1e-5, 0.25),
    # θ2 (viscous friction): a passive plant has θ2 >= 0; 100 × nominal is 10 V at 2 mm/s.
    GainRange("V·s/mm", 0.0, 5.0),
    # d (Coulomb friction, disturbance): a friction beyond the whole command cannot be overcome.
    GainRange("V", -10.0, 10.0),
)
ADAPTIVE_RANGES: dict[str, GainRange | PerParameter] = {
    # The sliding surface's corners: well below the 1 kHz loop's Nyquist rate (3142 rad/s).
    "kp_1_s": GainRange("1/s", 0.1, 1000.0),
    "ks_1_s": GainRange("1/s", 0.0, 1000.0),
    # K/θ1 = 4000 rad/s at the nominal plant for 10 V·s/mm, beyond any usable bandwidth.
    "k_v_s_mm": GainRange("V·s/mm", 0.001, 10.0),
    # γ up to 250 × the reference: each estimate could cross its box within a few periods.
    "gamma": (GainRange("V·s⁴/mm³", 0.0, 1e-2), GainRange("V·s²/mm³", 0.0, 0.1), GainRange("V/mm", 0.0, 500.0)),
    "theta_min": THETA_RANGES,
    "theta_max": THETA_RANGES,
    "theta0": THETA_RANGES,
}
ARC_RANGES: dict[str, GainRange | PerParameter] = {
    **ADAPTIVE_RANGES,
    # ε divides the robust gain h = Σ θM²φ²/ε: below 0.01 V·mm/s, h/4 on the reference box is
    # over 25 V·s/mm and velocity noise alone saturates the command (the paper's 0.005 did).
    "epsilon": (GainRange("V·mm/s", 0.01, 1e6), GainRange("V·mm/s", 0.01, 1e6), GainRange("V·mm/s", 0.01, 1e6)),
}
