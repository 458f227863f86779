"""``controllers``: the shared sync and estimates sections, and one section per registered controller.

Each controller's section is generated from the settings it declares in
:mod:`arcsync_core.registry` (three numbers per key, bounded as declared), in registry order
between ``sync`` and ``estimates``; a new controller needs nothing here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pydantic import create_model, model_validator

from arcsync_core.registry import REGISTRY
from arcsync_core.registry.spec import Bound, ControllerSpec
from server.config.fields import NonNegativePerAxis, PerAxis, PositivePerAxis, Strict


class SyncConfig(Strict):
    kp_1_s: PositivePerAxis
    ks_1_s: NonNegativePerAxis


class EstimateBox(Strict):
    initial: PerAxis
    min: PerAxis
    max: PerAxis

    @model_validator(mode="after")
    def _inside(self) -> EstimateBox:
        for axis in range(3):
            lo, hi, x0 = self.min[axis], self.max[axis], self.initial[axis]
            if lo > hi:
                raise ValueError(f"min[{axis}]: {lo} is above max[{axis}] {hi}")
            if not lo <= x0 <= hi:
                raise ValueError(f"initial[{axis}]: {x0} is outside its box [{lo}, {hi}]")
        return self


class EstimatesConfig(Strict):
    theta1_v_s2_mm: EstimateBox
    theta2_v_s_mm: EstimateBox
    d_v: EstimateBox

    @model_validator(mode="after")
    def _positive_inertia(self) -> EstimatesConfig:
        for axis, lo in enumerate(self.theta1_v_s2_mm.min):
            if lo <= 0:
                raise ValueError(f"theta1_v_s2_mm.min[{axis}]: {lo} must be > 0 (θ1 is an inertia)")
        return self


_PER_AXIS: dict[Bound, Any] = {"finite": PerAxis, "positive": PositivePerAxis, "non_negative": NonNegativePerAxis}
"""The pydantic type of a setting's three numbers by its declared bound (the same types, and so
the same messages, as the hand-written sections had)."""


def section_model(spec: ControllerSpec) -> type[Strict]:
    """The pydantic model of ``controllers.<spec.name>``: one per-axis key per declared setting."""
    fields: dict[str, Any] = {
        s.name: (_PER_AXIS[s.bound], ... if s.default is None else list(s.default)) for s in spec.settings
    }
    return create_model(f"{spec.name.title().replace('_', '')}Config", __base__=Strict, **fields)


SECTION_MODELS: dict[str, type[Strict]] = {spec.name: section_model(spec) for spec in REGISTRY}


class ControllerSections(Strict):
    """The base of :data:`ControllersConfig`: reading a controller's section by name."""

    def section(self, name: str) -> Strict:
        """``controllers.<name>``, or for a controller tuned like another and absent, that one's."""
        own: Strict | None = getattr(self, name)
        if own is not None:
            return own
        parent = next(spec.tuned_like for spec in REGISTRY if spec.name == name)
        assert parent is not None  # only a section with a parent may be absent
        return self.section(parent)


def _controllers_model() -> type[ControllerSections]:
    fields: dict[str, Any] = {"sync": (SyncConfig, ...)}
    for spec in REGISTRY:
        model = SECTION_MODELS[spec.name]
        if spec.section_required:
            fields[spec.name] = (model, ...)
        elif spec.tuned_like is not None:
            fields[spec.name] = (model | None, None)
        else:
            fields[spec.name] = (model, model())
    fields["estimates"] = (EstimatesConfig, ...)
    return create_model("ControllersConfig", __base__=ControllerSections, **fields)


if TYPE_CHECKING:

    class ControllersConfig(ControllerSections):
        """What mypy sees of the generated model: the shared sections (the others by :meth:`section`)."""

        sync: SyncConfig
        estimates: EstimatesConfig

else:
    # Generated: the fields depend on the registry (a class statement cannot list them).
    ControllersConfig = _controllers_model()
