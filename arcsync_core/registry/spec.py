"""What a controller declares, once: its name, its gains, its config section and its builder.

A :class:`ControllerSpec` is the one description of a controller kind that every other layer
reads: the config generates the pydantic model of ``controllers.<name>`` from its
:class:`Setting` list and calls its builder; the REST API enumerates the registered names and
publishes the gains' ranges; the machine lets ``PATCH /api/gains`` change exactly its
:class:`Gain` list; the console shows the per-axis ones.  Standard library only at import: no
numpy, no pydantic, no compiled kernel (a builder imports its controller class when it builds).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from arcsync_core.gain_ranges import PARAMETER_NAMES, GainRange, PerParameter

if TYPE_CHECKING:
    # Types only: the registry declares the controllers without importing their numerics (numpy,
    # the compiled kernel); a builder imports its controller class when it is called.
    import numpy as np
    from numpy.typing import NDArray

    from arcsync_core.controllers import AnyController
    from arcsync_core.plant import PlantParams

    FloatArray = NDArray[np.float64]

Bound = Literal["finite", "positive", "non_negative"]
"""What a config setting's three numbers must be: finite, > 0, or >= 0 (NaN and inf never)."""


@dataclass(frozen=True)
class Gain:
    """One gain of a running controller: the controller object's field ``name``, which
    ``PATCH /api/gains`` may change.

    ``ranges``: one :class:`GainRange` for a per-axis gain (shape (3,)), or one range per
    parameter column (θ1, θ2, d) for an axis × parameter gain (shape (3, 3)): their units differ.
    ``symbol``: the console's short label (``kp``); a per-axis gain with a symbol gets inputs
    in the console's gain panel, the others stay with the REST API.
    """

    name: str
    ranges: GainRange | PerParameter
    symbol: str = ""

    @property
    def per_axis(self) -> bool:
        """True for shape (3,) (one value per axis), False for (3 axes, 3 parameters)."""
        return isinstance(self.ranges, GainRange)

    @property
    def label(self) -> str:
        """The symbol with its unit, ``kp [V/mm]`` (per-axis gains)."""
        unit = self.ranges.unit if isinstance(self.ranges, GainRange) else ", ".join(r.unit for r in self.ranges)
        return f"{self.symbol or self.name} [{unit}]"

    def public(self) -> dict[str, Any]:
        """The range(s) as plain data: ``{unit, min, max}``, or one such per parameter name."""
        if isinstance(self.ranges, GainRange):
            return self.ranges.public()
        return {pname: r.public() for pname, r in zip(PARAMETER_NAMES, self.ranges, strict=True)}


@dataclass(frozen=True)
class Setting:
    """One key of the controller's config section ``controllers.<name>``: three numbers, one
    per axis, each ``bound``; ``default`` None makes the key required."""

    name: str
    bound: Bound
    default: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class ControllerInputs:
    """What a builder gets: the scenario's values every controller may use, and its own section.

    ``kp_1_s``, ``ks_1_s`` [1/s], (3,): the sliding surface's weights (``controllers.sync``).
    ``theta0``, ``theta_min``, ``theta_max``: the estimates and their box (``controllers.estimates``),
    (3 axes, 3 parameters θ1 [V·s²/mm], θ2 [V·s/mm], d [V]).  ``section``: the controller's own
    settings by name, each (3,), in the units its :class:`Setting` names carry.
    """

    plant: PlantParams
    command_limit_v: float
    kp_1_s: FloatArray
    ks_1_s: FloatArray
    theta0: FloatArray
    theta_min: FloatArray
    theta_max: FloatArray
    section: Mapping[str, FloatArray]


Builder = Callable[[ControllerInputs], "AnyController"]


@dataclass(frozen=True)
class ControllerSpec:
    """A controller kind, declared once (see the module docstring).

    ``console_group``: the folder of the console's gain panel that shows its per-axis gains
    (kinds that share a folder share its inputs).  ``tuned_like``: a config without
    ``controllers.<name>`` gives this controller the section of that other one instead (a
    variant tuned like its parent); None: the section is required unless every setting has a
    default.
    """

    name: str
    gains: tuple[Gain, ...]
    settings: tuple[Setting, ...]
    build: Builder
    console_group: str
    tuned_like: str | None = None
    _by_name: Mapping[str, Gain] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_name", {g.name: g for g in self.gains})

    @property
    def gain_names(self) -> tuple[str, ...]:
        """The gains ``PATCH /api/gains`` may change, in their published order."""
        return tuple(g.name for g in self.gains)

    @property
    def section_required(self) -> bool:
        """Whether a config must give ``controllers.<name>``."""
        return self.tuned_like is None and any(s.default is None for s in self.settings)

    def ranges(self) -> dict[str, GainRange | PerParameter]:
        """Every gain's declared range(s) by name."""
        return {g.name: g.ranges for g in self.gains}

    def public_ranges(self) -> dict[str, Any]:
        """The ranges as plain data (``GET /api/gains`` and the console)."""
        return {g.name: g.public() for g in self.gains}

    def console_gains(self) -> tuple[Gain, ...]:
        """The per-axis gains the console's panel edits (the matrices stay with REST)."""
        return tuple(g for g in self.gains if g.per_axis and g.symbol)
