"""The controller registry: every controller kind the project offers, one line each.

A controller is one module that declares a :class:`~arcsync_core.registry.spec.ControllerSpec`
(name, gains with units and bounds, config settings, builder) plus one line in ``REGISTRY``
below.  The config, the REST schemas, the machine's gain commands and the console's gain panel
all read it from here.  Order matters: it is the order of the REST enumeration and the console.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Literal

from arcsync_core.gain_ranges import GainRange, PerParameter
from arcsync_core.registry import adaptive, pid
from arcsync_core.registry.spec import ControllerSpec

REGISTRY: tuple[ControllerSpec, ...] = (
    pid.PID,
    adaptive.AC,
    adaptive.ARC,
)

SPECS: Mapping[str, ControllerSpec] = {spec.name: spec for spec in REGISTRY}
CONTROLLER_NAMES: tuple[str, ...] = tuple(SPECS)
"""The registered controllers' names, in registry order."""

if TYPE_CHECKING:
    ControllerName = str
else:
    # A Literal of the registered names, built at import so that pydantic's enumeration (its
    # OpenAPI enum and its "Input should be 'pid', 'ac' or 'arc'") follows the registry.
    ControllerName = Literal[CONTROLLER_NAMES]

GAIN_RANGES: Mapping[str, Mapping[str, GainRange | PerParameter]] = {s.name: s.ranges() for s in REGISTRY}
"""Every gain's declared range per controller: name → range (per-axis gains) or one range per
parameter column (θ1, θ2, d) for the (3, 3) ones.  The controllers enforce them when built, so the
config loader, ``PATCH /api/gains`` and an identification's apply all refuse what lies outside."""


def controller_spec(name: str) -> ControllerSpec:
    """The registered controller ``name``; KeyError naming the registered ones otherwise."""
    try:
        return SPECS[name]
    except KeyError:
        raise KeyError(f"controller {name!r}: not registered (one of {', '.join(CONTROLLER_NAMES)})") from None


def gain_ranges(name: str) -> dict[str, Any]:
    """The ranges of ``name``'s gains as plain data (for ``GET /api/gains`` and the console)."""
    return controller_spec(name).public_ranges()
