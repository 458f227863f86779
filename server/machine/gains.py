"""A running controller's gains as the registry declares them: which ``PATCH /api/gains`` may
change, and their values in force (for ``GET /api/gains``)."""

from __future__ import annotations

import numpy as np

from arcsync_core.controllers import AnyController
from arcsync_core.registry import controller_spec

GainValues = dict[str, list[float] | list[list[float]]]
"""Gains by name: per axis (3 values) or per axis × parameter (3 × 3: θ1, θ2, d)."""


def gain_names(controller: AnyController) -> tuple[str, ...]:
    """The fields of a controller that ``PATCH /api/gains`` may change (its registry entry's gains)."""
    return controller_spec(controller.kind).gain_names


def gains_of(controller: AnyController) -> GainValues:
    """The gains in force, as lists (per axis, or per axis × parameter)."""
    return {name: np.asarray(getattr(controller, name)).tolist() for name in gain_names(controller)}
