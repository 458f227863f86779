"""Trace rows as JSON: the per-axis vectors, the parameter estimates and a telemetry sample.

A row is one 1-D float array in the loop's trace format (:data:`server.machine.trace.TRACE_COLUMNS`);
what a missing value is on the wire (``None``, a null estimate) is decided here, once, for
``/api/state``, ``/api/estimates`` and the telemetry stream.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from server.api.schemas import TELEMETRY_FIELDS
from server.api.state_doc import vec
from server.machine.trace import COL
from server.service.recorder import state_of

__all__ = ["estimates", "sample", "vec"]


def estimates(row: np.ndarray) -> list[list[float]] | None:
    """The adaptive controllers' estimates, 3 axes x (θ1, θ2, d); None when the controller keeps none."""
    values = row[COL["estimate_0_theta1"] : COL["estimate_0_theta1"] + 9]
    if np.all(np.isnan(values)):
        return None
    return values.reshape(3, 3).tolist()


def sample(row: np.ndarray, fields: Sequence[str] | None) -> dict[str, Any]:
    """One telemetry message: tick, time [s], state and ``fields`` (all of :data:`TELEMETRY_FIELDS`
    if None), a missing per-axis value as None."""
    out: dict[str, Any] = {"tick": int(row[COL["tick"]]), "t_s": float(row[COL["t_s"]]), "state": state_of(row)}
    for name in fields or TELEMETRY_FIELDS:
        if name == "estimates":
            out[name] = estimates(row)
        else:
            out[name] = [None if math.isnan(x) else x for x in vec(row, name)]
    return out
