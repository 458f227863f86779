"""arcsync_core: the plant, trajectories, controllers, estimators and batch simulation.

numpy and the standard library only; no I/O and no clock.  Every array that carries a
per-axis quantity has the axis as its last dimension (shape ``(..., 3)``); batch simulation
puts trials in front (shape ``(n_trials, 3)``).  Units are mm, s and V throughout, and names
carry them (``_mm``, ``_mm_s``, ``_s``, ``_v``).
"""

from arcsync_core.errors import ArcsyncError, ConfigError, ParameterError

__all__ = ["ArcsyncError", "ConfigError", "ParameterError"]
