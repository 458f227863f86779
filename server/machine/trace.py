"""The trace format: one row of floats per period, the columns named once here, and the machine states a row stores.

Every layer that reads rows (the loop's ring, the recorder, storage, the console's plots) names
columns through :data:`COL` and :func:`row_vector` rather than by position.
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

# Telemetry/trace columns, in order; one row per period.
TRACE_COLUMNS: tuple[str, ...] = (
    "tick",
    "t_s",
    "state",
    "move_id",
    "desired_mm_0",
    "desired_mm_1",
    "desired_mm_2",
    "measured_mm_0",
    "measured_mm_1",
    "measured_mm_2",
    "velocity_mm_s_0",
    "velocity_mm_s_1",
    "velocity_mm_s_2",
    "tracking_error_mm_0",
    "tracking_error_mm_1",
    "tracking_error_mm_2",
    "sync_error_mm_0",
    "sync_error_mm_1",
    "sync_error_mm_2",
    "command_v_0",
    "command_v_1",
    "command_v_2",
    *(f"estimate_{axis}_{p}" for axis in range(3) for p in ("theta1", "theta2", "d")),
)
COL = {name: i for i, name in enumerate(TRACE_COLUMNS)}
N_COLUMNS = len(TRACE_COLUMNS)


def axis_columns(name: str) -> slice:
    """The three per-axis columns of ``name`` (e.g. ``"measured_mm"``) in a trace row."""
    start = COL[f"{name}_0"]
    return slice(start, start + 3)


def row_vector(row: NDArray[np.float64], name: str) -> NDArray[np.float64]:
    """The per-axis values of ``name`` in one trace row, shape (3,) (a view)."""
    return row[axis_columns(name)]


class MachineState(StrEnum):
    DISABLED = "disabled"
    ENABLED = "enabled"
    MOVING = "moving"
    FAULT = "fault"
    ESTOP = "estop"


STATE_CODES = {s: i for i, s in enumerate(MachineState)}
STATES_BY_CODE = dict(enumerate(MachineState))


def trace_row(
    tick: int,
    t_s: float,
    state: MachineState,
    move_id: int,
    desired_mm: NDArray[np.float64],
    measured_mm: NDArray[np.float64],
    velocity_mm_s: NDArray[np.float64],
    tracking_error_mm: NDArray[np.float64],
    sync_error_mm: NDArray[np.float64],
    command_v: NDArray[np.float64],
    estimates: NDArray[np.float64] | None,
) -> NDArray[np.float64]:
    """One trace row (N_COLUMNS,): the per-axis values (3,) each [mm], [mm/s], [V]; ``estimates``
    the adaptive estimates (3, 3) axis × (θ1, θ2, d), None (no adaptive controller): NaN there."""
    row = np.empty(N_COLUMNS)
    write_trace_row(
        row,
        tick,
        t_s,
        state,
        move_id,
        desired_mm,
        measured_mm,
        velocity_mm_s,
        tracking_error_mm,
        sync_error_mm,
        command_v,
        estimates,
    )
    return row


def write_trace_row(
    out: NDArray[np.float64],
    tick: int,
    t_s: float,
    state: MachineState,
    move_id: int,
    desired_mm: NDArray[np.float64],
    measured_mm: NDArray[np.float64],
    velocity_mm_s: NDArray[np.float64],
    tracking_error_mm: NDArray[np.float64],
    sync_error_mm: NDArray[np.float64],
    command_v: NDArray[np.float64],
    estimates: NDArray[np.float64] | None,
) -> None:
    """:func:`trace_row` written into ``out`` (N_COLUMNS,), every column.  (The machine's period
    writes its row in compiled code, at :data:`VECTORS_AT` and :data:`ESTIMATES_AT`.)"""
    out[_HEAD] = (tick, t_s, STATE_CODES[state], move_id)
    out[_DESIRED] = desired_mm
    out[_MEASURED] = measured_mm
    out[_VELOCITY] = velocity_mm_s
    out[_TRACKING] = tracking_error_mm
    out[_SYNC] = sync_error_mm
    out[_COMMAND] = command_v
    if estimates is None:
        out[_ESTIMATES] = np.nan
    else:
        out[_ESTIMATES] = estimates.reshape(-1)


_DESIRED = axis_columns("desired_mm")
_MEASURED = axis_columns("measured_mm")
_VELOCITY = axis_columns("velocity_mm_s")
_TRACKING = axis_columns("tracking_error_mm")
_SYNC = axis_columns("sync_error_mm")
_COMMAND = axis_columns("command_v")
_HEAD = slice(COL["tick"], COL["move_id"] + 1)
_ESTIMATES = slice(COL["estimate_0_theta1"], N_COLUMNS)

VECTORS_AT = COL["desired_mm_0"]
"""The first of the row's 18 per-axis columns (desired, measured, velocity, tracking error, sync
error, command; 3 each, in that order): where the compiled period writes them
(:func:`arcsync_core.kernel.period_kernel.write_vectors`)."""
ESTIMATES_AT = _ESTIMATES.start
"""The first of the 9 estimate columns (axis-major), likewise."""
COMMAND_COLUMNS = _COMMAND
assert (COL["tick"], COL["t_s"], COL["state"], COL["move_id"]) == (0, 1, 2, 3)
_VECTORS = [_DESIRED, _MEASURED, _VELOCITY, _TRACKING, _SYNC, _COMMAND]
assert [slice(VECTORS_AT + 3 * k, VECTORS_AT + 3 + 3 * k) for k in range(6)] == _VECTORS
assert _COMMAND.stop == ESTIMATES_AT
