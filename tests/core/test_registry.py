"""The controller registry: the shipped entries, what each declares, and what a variant tuned
like another gets from the config."""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import numpy as np
import pytest
import yaml

from arcsync_core.controllers import AdaptiveController, PidController
from arcsync_core.registry import CONTROLLER_NAMES, GAIN_RANGES, REGISTRY, controller_spec
from arcsync_core.registry.adaptive import ARC, ARC_SETTINGS, build_arc
from arcsync_core.registry.spec import ControllerInputs, ControllerSpec
from server.config import SECTION_MODELS, parse_config
from server.config.building import build, controller
from tests.paths import REFERENCE

REF: dict[str, Any] = yaml.safe_load(REFERENCE.read_text(encoding="utf-8"))


def test_the_shipped_controllers_are_the_registry_entries_in_their_published_order() -> None:
    # The order is the REST enumeration's and the console dropdown's: the shipped three keep
    # their places, a new controller comes after them.
    assert CONTROLLER_NAMES[:3] == ("pid", "ac", "arc") and len(set(CONTROLLER_NAMES)) == len(CONTROLLER_NAMES)
    assert tuple(spec.name for spec in REGISTRY) == CONTROLLER_NAMES
    assert controller_spec("pid").gain_names == ("kp_v_mm", "ki_v_mm_s", "kd_v_s_mm", "ks_v_mm")
    adaptive = ("kp_1_s", "ks_1_s", "k_v_s_mm", "gamma", "theta_min", "theta_max", "theta0")
    assert controller_spec("ac").gain_names == adaptive
    assert controller_spec("arc").gain_names == (*adaptive, "epsilon")
    with pytest.raises(KeyError, match="not registered"):
        controller_spec("nope")


def test_each_entry_builds_its_kind_and_declares_ranges_its_controller_enforces() -> None:
    _, _, built = build(REFERENCE)
    for spec in REGISTRY:
        ctrl = built[spec.name]
        assert ctrl.kind == spec.name
        assert set(GAIN_RANGES[spec.name]) == set(spec.gain_names)
        for gain in spec.gains:
            assert hasattr(ctrl, gain.name), (spec.name, gain.name)
            assert np.shape(getattr(ctrl, gain.name)) == ((3,) if gain.per_axis else (3, 3))
    assert isinstance(built["pid"], PidController)
    ac, arc = built["ac"], built["arc"]
    assert isinstance(ac, AdaptiveController) and isinstance(arc, AdaptiveController)
    assert (ac.robust, ac.projection, arc.robust, arc.projection) == (False, False, True, True)


def test_config_sections_are_generated_from_the_declared_settings() -> None:
    for spec in REGISTRY:
        assert tuple(SECTION_MODELS[spec.name].model_fields) == tuple(s.name for s in spec.settings)
    assert SECTION_MODELS["pid"].model_fields["ks_v_mm"].default == [0.0, 0.0, 0.0]


def _arc_inputs(data: dict[str, Any]) -> ControllerInputs:
    """What the config gives ARC's builder for ``data``."""
    cfg = parse_config(data)
    ctrl = controller(cfg, "arc")
    assert isinstance(ctrl, AdaptiveController)
    return ControllerInputs(
        plant=None,  # type: ignore[arg-type]  # unused by the adaptive builders
        command_limit_v=ctrl.command_limit_v,
        kp_1_s=ctrl.kp_1_s,
        ks_1_s=ctrl.ks_1_s,
        theta0=ctrl.theta0,
        theta_min=ctrl.theta_min,
        theta_max=ctrl.theta_max,
        section={k: np.asarray(v) for k, v in data["controllers"]["arc"].items()},
    )


def test_a_variant_tuned_like_another_needs_no_section_of_its_own() -> None:
    def build_variant(inputs: ControllerInputs) -> AdaptiveController:
        return dataclasses.replace(build_arc(inputs), ks_1_s=np.zeros(3), kind="variant")

    variant = ControllerSpec(
        "variant", ARC.gains, ARC_SETTINGS, build_variant, console_group="AC/ARC gains", tuned_like="arc"
    )
    assert not variant.section_required and ARC.section_required
    built = variant.build(_arc_inputs(copy.deepcopy(REF)))
    assert isinstance(built, AdaptiveController)
    assert built.kind == "variant" and built.ks_1_s.tolist() == [0.0, 0.0, 0.0] and built.robust
