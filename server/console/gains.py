"""The gain fields of one operator's panel: a folder per controller family, a text field per gain and axis.

Values are read as typed (:mod:`server.console.inputs`) and compared with those in force; only the
changed ones go to ``PATCH /api/gains``'s service call, whose bounds refuse what is out of range.
A change by more than :data:`CONFIRM_FACTOR` (either way, or a change of sign) asks first; a
value outside the gain's range is not asked about but sent, so that the service's refusal (the
same words as REST's) is what the operator reads.
"""

from __future__ import annotations

from typing import Any

from arcsync_core.gain_ranges import GainRange
from arcsync_core.registry import REGISTRY, controller_spec
from arcsync_core.registry.spec import Gain
from server.console.inputs import format_number, parse_number
from server.service.requests import GainsPatch
from server.service.service import Service

CONFIRM_FACTOR = 2.0
"""A gain changed by more than this factor (up or down) is applied only after the operator confirms."""


def console_gain_groups() -> dict[str, tuple[Gain, ...]]:
    """The gain panel's folders, from the registry: folder title → the per-axis gains its
    controllers declare for the console, in registry order (a gain shared by several, once).

    The (axis × parameter) matrices (adaptation rates, boxes, ε) stay with PATCH /api/gains: nine
    numbers each are more than an operator should retype on a running machine."""
    groups: dict[str, dict[str, Gain]] = {}
    for spec in REGISTRY:
        group = groups.setdefault(spec.console_group, {})
        for gain in spec.console_gains():
            group.setdefault(gain.name, gain)
    return {title: tuple(gains.values()) for title, gains in groups.items()}


def units_markdown(gains: tuple[Gain, ...]) -> str:
    """One line per gain: its field name, symbol with unit, and range (``kp_1_s``: kp [1/s], 0 … 500)."""
    lines = []
    for gain in gains:
        bound = ""
        if isinstance(gain.ranges, GainRange):
            bound = f", {format_number(gain.ranges.minimum)} … {format_number(gain.ranges.maximum)}"
        lines.append(f"`{gain.name}`: {gain.label}{bound}")
    return "  \n".join(lines)


def family_of(controller: str) -> str:
    """The gain panel's folder of ``controller``."""
    return controller_spec(controller).console_group


def shown_gains(controller: str) -> frozenset[str]:
    """The gains of ``controller`` that its folder shows (a folder may hold more, of its other kinds)."""
    return frozenset(g.name for g in controller_spec(controller).console_gains())


def is_large_change(old: float, new: float) -> bool:
    """Whether ``old`` → ``new`` changes by more than :data:`CONFIRM_FACTOR` or changes sign."""
    if old == new:
        return False
    if old == 0.0 or new == 0.0 or (old < 0.0) != (new < 0.0):
        return True
    ratio = abs(new / old)
    return ratio > CONFIRM_FACTOR or ratio < 1.0 / CONFIRM_FACTOR


class GainFields:
    """The text fields of every family's gains (only the active controller's folder is visible)."""

    def __init__(self, gui: Any, groups: dict[str, tuple[Gain, ...]]) -> None:
        self.inputs: dict[str, dict[str, list[Any]]] = {}
        self.folders: dict[str, Any] = {}
        self.specs: dict[str, Gain] = {g.name: g for gains in groups.values() for g in gains}
        for family, gains in groups.items():
            folder = gui.add_folder(family)
            self.folders[family] = folder
            self.inputs[family] = {}
            with folder:
                # The fields carry REST's names (what a refusal names); their units and bounds here.
                gui.add_markdown(units_markdown(gains))
                for gain in gains:
                    self.inputs[family][gain.name] = [
                        gui.add_text(f"{gain.name}[{axis}]", initial_value="0", hint=f"{gain.label}, axis {axis}")
                        for axis in range(3)
                    ]

    def show(self, controller: str, in_force: dict[str, Any]) -> None:
        """Show ``controller``'s folder with the values ``in_force`` (name → per-axis values)."""
        family = family_of(controller)
        shown = shown_gains(controller)
        for fam, folder in self.folders.items():
            folder.visible = fam == family
        for name, inputs in self.inputs[family].items():
            for handle in inputs:
                if handle.visible != (name in shown):  # a kind of the folder without this gain
                    handle.visible = name in shown
            if name not in shown:
                continue
            for axis, handle in enumerate(inputs):
                handle.value = format_number(float(in_force[name][axis]))

    def changed(self, controller: str, in_force: dict[str, Any]) -> dict[str, list[float]]:
        """The gains whose fields differ from ``in_force``: name → the three values as typed.

        Raises :class:`ServiceError` for a field that is blank or not a number (nothing applied)."""
        changed: dict[str, list[float]] = {}
        shown = shown_gains(controller)
        for name, inputs in self.inputs[family_of(controller)].items():
            if name not in shown:
                continue
            values = [parse_number(i.label, str(i.value)) for i in inputs]
            if values != [float(v) for v in in_force[name]]:
                changed[name] = values
        return changed

    def in_range(self, name: str, value: float) -> bool:
        """Whether ``value`` is inside gain ``name``'s range (the bound the service checks)."""
        ranges = self.specs[name].ranges if name in self.specs else None
        if not isinstance(ranges, GainRange):
            return True
        return ranges.minimum <= value <= ranges.maximum

    def large_changes(self, changed: dict[str, list[float]], in_force: dict[str, Any]) -> str:
        """A markdown before/after table of the changes that need confirming ("" if none): large
        ones inside the gain's range (one outside it is for the service to refuse)."""
        rows = [
            f"| {name}[{axis}] | {format_number(float(in_force[name][axis]))} | {format_number(new)} |"
            for name, values in changed.items()
            for axis, new in enumerate(values)
            if is_large_change(float(in_force[name][axis]), new) and self.in_range(name, new)
        ]
        return "" if not rows else "\n".join(["| gain | in force | new |", "|---|---|---|", *rows])

    @staticmethod
    def patch(svc: Service, controller: str, changed: dict[str, list[float]]) -> dict[str, Any]:
        """Apply ``changed`` to ``controller`` through the service (REST's bounds and audit)."""
        patch = GainsPatch.model_validate({"controller": controller, "gains": changed})
        return svc.patch_gains(patch, actor="console")
