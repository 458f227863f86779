"""exp(x) for x ≤ 0 in plain arithmetic, so that a loop calling it can be vectorised.

The friction sub-steps evaluate the Stribeck term exp(−ẋ²/v_s²) once per slow axis and
sub-step, the one transcendental of a period.  libm's ``exp`` is a call, which keeps a loop
over the batch's slow axes scalar; this one is a branch-free sequence of multiplies, adds and
selects (no table, no bit casts), which LLVM vectorises across the axes (AVX2: four at once).

Method (Cody–Waite): x = k ln2 + r with k = rint(x / ln2) and |r| ≤ ln2/2, ln2 split in a
high part with trailing zero bits (k·LN2_HI is exact for |k| < 2¹¹) and a low part; exp(r) by
its Taylor series to r¹³ in Horner form (truncation below 2⁻⁵⁵ relative); 2^k as the product of
the powers 2^(−2^i) picked by the bits of −k (exact: powers of two).  Measured against libm over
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
    p = C13
    p = C12 + r * p
    p = C11 + r * p
    p = C10 + r * p
    p = C9 + r * p
    p = C8 + r * p
    p = C7 + r * p
    p = C6 + r * p
    p = C5 + r * p
    p = C4 + r * p
    p = C3 + r * p
    p = C2 + r * p
    p = 1.0 + r * p
    p = 1.0 + r * p
    # 2^k, k in [-1021, 0]: one factor per bit of -k < 2^10.
    m = int(-k)
    scale = 1.0
    scale *= 0.5 if m & 1 else 1.0
    scale *= 0.25 if m & 2 else 1.0
    scale *= 0.0625 if m & 4 else 1.0
    scale *= 0.00390625 if m & 8 else 1.0
    scale *= 1.52587890625e-05 if m & 16 else 1.0
    scale *= 2.3283064365386963e-10 if m & 32 else 1.0
    scale *= 5.421010862427522e-20 if m & 64 else 1.0
    scale *= 2.938735877055719e-39 if m & 128 else 1.0
    scale *= 8.636168555094445e-78 if m & 256 else 1.0
    scale *= 7.458340731200207e-155 if m & 512 else 1.0
    result: float = p * scale
    return result
