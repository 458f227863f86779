"""Array types the kernel's signatures use (numpy's, for mypy; numba infers its own)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
