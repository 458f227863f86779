"""The gains a campaign may search: each name, the config key it sets and the range it may take.

A point sets every axis of a per-axis gain to the same value (the axes' loads differ, but the
sliding surface and the adaptation are written per unit of load already; one value per gain keeps
the search at ten dimensions).  The ranges are the registry's (``ARC_RANGES``) so that the
optimiser can never propose a gain the machine would refuse.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

from arcsync_core.gain_ranges import ARC_RANGES, GainRange

MAX_OBSERVER_HZ = 1000.0
"""Upper bound of the observer bandwidth searched [Hz]: the config accepts any positive value, but
above ~1/(2π·Ts) the discrete observer is unstable at every rate the configs use."""


@dataclass(frozen=True)
class TunableGain:
    """A searchable gain: the dotted config path it sets, whether that key is per axis (three
    numbers) or a scalar, and its admissible range."""

    name: str
    path: str
    per_axis: bool
    bounds: GainRange


def _column(name: str, column: int) -> GainRange:
    ranges = ARC_RANGES[name]
    assert isinstance(ranges, tuple)
    return ranges[column]


def _vector(name: str) -> GainRange:
    rng = ARC_RANGES[name]
    assert isinstance(rng, GainRange)
    return rng


TUNABLE: dict[str, TunableGain] = {
    g.name: g
    for g in (
        TunableGain("k_v_s_mm", "controllers.arc.k_v_s_mm", True, _vector("k_v_s_mm")),
        TunableGain("gamma_theta1", "controllers.arc.gamma_theta1", True, _column("gamma", 0)),
        TunableGain("gamma_theta2", "controllers.arc.gamma_theta2", True, _column("gamma", 1)),
        TunableGain("gamma_d", "controllers.arc.gamma_d", True, _column("gamma", 2)),
        TunableGain("epsilon_theta1", "controllers.arc.epsilon_theta1", True, _column("epsilon", 0)),
        TunableGain("epsilon_theta2", "controllers.arc.epsilon_theta2", True, _column("epsilon", 1)),
        TunableGain("epsilon_d", "controllers.arc.epsilon_d", True, _column("epsilon", 2)),
        TunableGain(
            "observer_bandwidth_hz", "velocity_estimator.bandwidth_hz", False, GainRange("Hz", 1.0, MAX_OBSERVER_HZ)
        ),
        # The sliding surface is shared with AC (controllers.sync): tuning it retunes AC's too.
        TunableGain("kp_1_s", "controllers.sync.kp_1_s", True, _vector("kp_1_s")),
        TunableGain("ks_1_s", "controllers.sync.ks_1_s", True, _vector("ks_1_s")),
    )
}
"""Every searchable gain by the name a space file uses."""


PARAMETER_COLUMN = {"theta1": 0, "theta2": 1, "d": 2}


def live_gains(point: dict[str, float], current: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The gains API's changes (``PATCH /api/gains`` names: per-axis lists, the γ and ε matrices as
    (3 axes, 3 parameters) lists with the point's columns replaced) that apply ``point`` to ARC
    with ``current`` gains in force; and the point's names that are no live gain (the observer)."""
    changes: dict[str, Any] = {}
    not_live: list[str] = []
    for name, value in point.items():
        if name in ("k_v_s_mm", "kp_1_s", "ks_1_s"):
            changes[name] = [float(value)] * 3
        elif name.startswith(("gamma_", "epsilon_")):
            matrix_name, _, parameter = name.partition("_")
            matrix = changes.get(matrix_name) or [list(map(float, row)) for row in current[matrix_name]]
            for row in matrix:
                row[PARAMETER_COLUMN[parameter]] = float(value)
            changes[matrix_name] = matrix
        else:
            not_live.append(name)
    return changes, not_live


def get_path(data: dict[str, Any], dotted: str) -> Any:
    """The value at ``dotted`` in a loaded YAML mapping (KeyError if absent)."""
    node: Any = data
    for key in dotted.split("."):
        node = node[key]
    return node


def set_path(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``dotted`` in a loaded YAML mapping, creating the mappings on the way."""
    node = data
    *path, last = dotted.split(".")
    for key in path:
        nxt = node.setdefault(key, {})
        if not isinstance(nxt, dict):
            raise KeyError(f"{dotted}: {key} is not a mapping")
        node = nxt
    node[last] = value


def apply_point(data: dict[str, Any], point: dict[str, float]) -> dict[str, Any]:
    """A copy of the config mapping ``data`` with the gains of ``point`` (name → value) set."""
    out = copy.deepcopy(data)
    for name, value in point.items():
        gain = TUNABLE[name]
        set_path(out, gain.path, [float(value)] * 3 if gain.per_axis else float(value))
    return out


def point_of_config(data: dict[str, Any], names: list[str]) -> dict[str, float] | None:
    """The config's own values of the gains ``names`` as a point, or None when one of them is not
    the same on every axis (it is then no point of the space)."""
    point: dict[str, float] = {}
    for name in names:
        gain = TUNABLE[name]
        try:
            value = get_path(data, gain.path)
        except KeyError:
            return None
        if gain.per_axis:
            if not isinstance(value, list) or len(set(value)) != 1:
                return None
            value = value[0]
        point[name] = float(value)
    return point
