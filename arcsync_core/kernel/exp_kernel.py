"""exp(x) for x ≤ 0 in plain arithmetic, so that a loop calling it can be vectorised.

The friction sub-steps evaluate the Stribeck term exp(−ẋ²/v_s²) once per slow axis and
sub-step, the one transcendental of a period.  libm's ``exp`` is a call, which keeps a loop
over the batch's slow axes scalar; this one is a branch-free sequence of multiplies, adds, a
conversion and a bit cast (no table), which LLVM vectorises across the axes (four at once).

Method (Cody–Waite): x = k ln2 + r with k = rint(x / ln2) and |r| ≤ ln2/2, ln2 split in a
high part with trailing zero bits (k·LN2_HI is exact for |k| < 2¹¹) and a low part; exp(r) by
its Taylor series to r¹³ (truncation below 2⁻⁵⁵ relative) in Estrin's form; 2^k exactly, by
writing k + 1023 into a double's exponent field.  Measured against libm over
[−745, 0] (``tests/core/test_exp_kernel.py``): within 2 ulp, exp(0) = 1 exactly.  Below
:data:`LOWEST` the result is exp(LOWEST) ≈ 3e−308 instead of a subnormal or zero: an
absolute difference under 1e−307, invisible next to any friction it multiplies.  NaN stays NaN.
"""

from __future__ import annotations

import numpy as np

from arcsync_core.kernel.jit import compiled

LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01
"""ln 2's leading 32 bits (its last 21 mantissa bits are zero)."""
LN2_LO = 1.90821492927058770002e-10
"""ln 2 − LN2_HI."""
LOWEST = -708.0
"""Arguments below are taken as this: exp(−708) ≈ 3.3e−308 is still a normal number."""

# 1/n! for the Horner form, n = 2 … 13.
C2 = 1.0 / 2.0
C3 = 1.0 / 6.0
C4 = 1.0 / 24.0
C5 = 1.0 / 120.0
C6 = 1.0 / 720.0
C7 = 1.0 / 5040.0
C8 = 1.0 / 40320.0
C9 = 1.0 / 362880.0
C10 = 1.0 / 3628800.0
C11 = 1.0 / 39916800.0
C12 = 1.0 / 479001600.0
C13 = 1.0 / 6227020800.0


@compiled
def exp_nonpositive(x: float) -> float:
    """exp(x) for x ≤ 0 (see the module docstring for accuracy and the clamp at LOWEST)."""
    if x < LOWEST:
        x = LOWEST
    k = np.rint(x * LOG2E)
    if k != k:
        k = 0.0  # NaN: any k gives NaN below; 0 keeps the integer conversion defined
    r = (x - k * LN2_HI) - k * LN2_LO
    # Estrin's scheme for the terms from r²: a few levels of independent multiply-adds instead
    # of Horner's chain of thirteen, so that one exp's latency stays near libm's (the sim HAL's
    # plant step waits on it a sub-step at a time); 1 + r added last, for accuracy.
    r2 = r * r
    r4 = r2 * r2
    high = ((C6 + C7 * r) + r2 * (C8 + C9 * r)) + r4 * ((C10 + C11 * r) + r2 * (C12 + C13 * r))
    h = ((C2 + C3 * r) + r2 * (C4 + C5 * r)) + r4 * high
    p = 1.0 + (r + r2 * h)
    # 2^k, k in [-1021, 0]: its exponent field set directly.
    scale = np.int64((int(k) + 1023) << 52).view(np.float64)
    result: float = p * scale
    return result
