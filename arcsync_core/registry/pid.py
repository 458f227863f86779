"""The PID baseline as a registry entry: independent PID per axis (+ an optional ks on es)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from arcsync_core.gain_ranges import PID_RANGES
from arcsync_core.registry.spec import ControllerInputs, ControllerSpec, Gain, Setting

if TYPE_CHECKING:
    from arcsync_core.controllers import AnyController


def build_pid(inputs: ControllerInputs) -> AnyController:
    """PID with ``controllers.pid``'s gains; the sync and estimates sections are not used."""
    # Imported here: declaring the controller must not load the compiled kernel (see spec).
    from arcsync_core.controllers import PidController

    s = inputs.section
    return PidController(s["kp_v_mm"], s["ki_v_mm_s"], s["kd_v_s_mm"], s["ks_v_mm"], inputs.command_limit_v)


PID = ControllerSpec(
    name="pid",
    gains=(
        Gain("kp_v_mm", PID_RANGES["kp_v_mm"], "kp"),
        Gain("ki_v_mm_s", PID_RANGES["ki_v_mm_s"], "ki"),
        Gain("kd_v_s_mm", PID_RANGES["kd_v_s_mm"], "kd"),
        Gain("ks_v_mm", PID_RANGES["ks_v_mm"], "ks"),
    ),
    settings=(
        Setting("kp_v_mm", "non_negative"),
        Setting("ki_v_mm_s", "non_negative"),
        Setting("kd_v_s_mm", "non_negative"),
        Setting("ks_v_mm", "non_negative", (0.0, 0.0, 0.0)),
    ),
    build=build_pid,
    console_group="PID gains",
)
