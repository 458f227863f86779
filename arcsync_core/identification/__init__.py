"""System identification of the three axes: an excitation to run, and a fit of the recorded trace.

Model, per axis (arc-math.md; the plant of :mod:`arcsync_core.plant`):

    θ1 ẍ + θ2 ẋ + F(ẋ) = v,      F = +f₊ while ẋ > 0,  F = -f₋ while ẋ < 0

θ1 [V·s²/mm], θ2 [V·s/mm], Coulomb friction f₊, f₋ [V] per direction, command v [V], position x
[mm].  The paper's eq. (1) writes the same axis as K0 / (s (τ s + 1)) with K0 = 1/θ2 [mm/(V·s)]
and τ = θ1/θ2 [s] (:func:`paper_constants`).

Excitation (:class:`Excitation`, :func:`design_excitation`): a *position reference* for a
closed-loop runner (any of the controllers, e.g. the PID baseline, which needs no model), not an
open-loop voltage.  Open loop, an unknown θ2 and friction make the drift of the position
unbounded, so only feedback keeps the axes inside their soft limits.  Its velocity is a
back-and-forth at cruise speed V with smooth cosine reversals, the cruise rippled by a few
cosines (2-9 Hz) that swing the speed between V/2 and V:

* Cruising keeps |ẋ| far above the Stribeck velocity most of the time, so the samples kept for
  the fit see constant Coulomb friction, and stiction (which the fit cannot model) is confined
  to the short reversals, which are dropped.
* Both directions are travelled equally, so f₊ and f₋ are each fitted from half the trace.
* The speed swing between V/2 and V separates θ2 (slope of v against ẋ) from f (offset); the
  ripple and reversal accelerations, at and above the motor corner 1/(2πτ) ≈ 1.6-6 Hz, make
  θ1 ẍ a large part of the command so θ1 is well conditioned.
* Everything is smooth (acceleration continuous), so a tracking controller follows it with a
  small error and no command spikes; all axes get the same reference shape, so the
  synchronisation interlock (which compares axes) stays quiet.

Fit (:func:`fit_trace`): the equation is linear in the parameters, but differentiating a
quantised encoder twice is hopeless sample by sample.  Every term is passed through the same
smooth, compact, zero-phase kernel h (a (1-u²)⁴ bump of half-width W): the derivatives fall on
the kernel (L[ẋ] = h' ∗ x, L[ẍ] = h'' ∗ x) and the command, held by the DAC over each period, is
integrated exactly against h.  The filtered equation θ1 L[ẍ] + θ2 L[ẋ] + L[F] = L[v] then holds
with no lag between its terms, whatever W; W only trades quantisation noise against bandwidth.
Windows that contain a slow sample (|ẋ| below ``min_speed_mm_s``: stiction and Stribeck) or a
saturated command (the plant got the limit, not the logged command) are excluded, so inside each
kept window the friction regressor is exactly ±1.  Ordinary least squares gives the estimates;
the standard errors are Newey-West (HAC) because filtered residuals are correlated over a window.
They describe noise only: the encoder's quantisation error, which aliases to low frequencies at
speeds near a whole number of counts per period, and measurement noise fed back by the loop leave
biases of about 0.1-1 % in θ (a few mV in f) that the intervals do not cover; the margin of
:meth:`IdentificationResult.proposed_box` does.

Arrays: traces have samples first and axes last, shape (n, 3).  Nothing here reads a clock or a
file.
"""

from arcsync_core.identification.excitation import Excitation, ExcitationMove, design_excitation
from arcsync_core.identification.fit import fit_trace
from arcsync_core.identification.model import (
    N_AXES,
    PARAMETERS,
    Z95,
    BoolArray,
    FloatArray,
    from_paper_constants,
    paper_constants,
)
from arcsync_core.identification.result import AxisFit, IdentificationResult, ParameterBox

__all__ = [
    "N_AXES",
    "PARAMETERS",
    "Z95",
    "AxisFit",
    "BoolArray",
    "Excitation",
    "ExcitationMove",
    "FloatArray",
    "IdentificationResult",
    "ParameterBox",
    "design_excitation",
    "fit_trace",
    "from_paper_constants",
    "paper_constants",
]
