"""The space file of ``arcsync tune``: which gains to search and how, over which plant families,
towards which objective; validated with pydantic at the edge like the config.

Any fault raises :class:`arcsync_core.ConfigError` naming the file, the key, the value and the
bound (``tune.yaml: gains.k_v_s_mm: low 2.0 is above high 1.0``).  A family's overrides are
applied to its config and the result is validated as a config, so a typo in an override path or
a bad value there is refused here too, before any evaluation runs.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import Field, ValidationError, model_validator

from arcsync_core.errors import ArcsyncError, ConfigError
from arcsync_core.tuning import Aggregate, ObjectiveWeights
from server.config import Strict, parse_config
from server.config.loading import _describe
from server.tuning.gains import TUNABLE, set_path

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
MAX_GENERATION = 1024
MAX_FAMILY_TRIALS = 100_000


class GainBoundsModel(Strict):
    low: Finite
    high: Finite
    scale: Literal["linear", "log"] = "linear"


class FamilyModel(Strict):
    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
    config: str | None = None
    overrides: dict[str, Any] = Field(default_factory=dict)
    trials: Annotated[int, Field(ge=1, le=MAX_FAMILY_TRIALS)] | None = None
    holdout_trials: Annotated[int, Field(ge=1, le=MAX_FAMILY_TRIALS)] | None = None
    weight: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0
    command_lag_cycles: Annotated[int, Field(ge=0, le=1)] | None = None


class AggregateModel(Strict):
    mean: NonNegative = 1.0
    worst: NonNegative = 1.0
    excess: NonNegative = 0.0


class ObjectiveModel(Strict):
    quantile: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.95
    tracking_quantile: NonNegative = 1.0
    tracking_max: NonNegative = 1.0
    sync_quantile: NonNegative = 1.0
    sync_max: NonNegative = 1.0
    saturation_mm: NonNegative = 1.0
    at_bound_mm: NonNegative = 0.1
    relative_to: Literal["pid", "none"] = "pid"
    aggregate: AggregateModel = AggregateModel()


class HoldoutModel(Strict):
    trials: Annotated[int, Field(ge=1, le=MAX_FAMILY_TRIALS)] = 1000


class SpaceModel(Strict):
    generation: Annotated[int, Field(ge=1, le=MAX_GENERATION)] = 16
    sampler: Literal["tpe", "random"] = "tpe"
    gains: dict[str, GainBoundsModel]
    families: Annotated[list[FamilyModel], Field(min_length=1, max_length=64)]
    objective: ObjectiveModel = ObjectiveModel()
    holdout: HoldoutModel = HoldoutModel()
    start_points: Annotated[list[dict[str, Finite]], Field(max_length=64)] = Field(default_factory=list)

    @model_validator(mode="after")
    def _unique_names(self) -> SpaceModel:
        names = [f.name for f in self.families]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"families: the name(s) {', '.join(dup)} appear more than once")
        return self


@dataclass(frozen=True)
class GainAxis:
    """One searched gain: its name (:data:`server.tuning.gains.TUNABLE`), bounds and scale."""

    name: str
    low: float
    high: float
    log: bool


@dataclass(frozen=True)
class Family:
    """One plant family: the validated config mapping it runs (overrides applied), trials per
    evaluation and in the held-out check, its weight in the objective and its command lag
    (cycles: 1 models a CiA 402 drive's synchronous RPDO, with the machine's predictor)."""

    name: str
    source: str
    config: dict[str, Any]
    trials: int | None
    holdout_trials: int | None
    weight: float
    command_lag_cycles: int


@dataclass(frozen=True)
class TuneSpace:
    """A validated space file."""

    path: str
    generation: int
    sampler: str
    gains: tuple[GainAxis, ...]
    families: tuple[Family, ...]
    weights: ObjectiveWeights
    aggregate: Aggregate
    relative_to_pid: bool
    holdout_trials: int
    start_points: tuple[dict[str, float], ...] = ()

    @property
    def gain_names(self) -> list[str]:
        return [g.name for g in self.gains]


def _read_yaml(path: Path, what: str) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of keys, got {type(data).__name__}")
    return data


def _check_gains(sp: Path, gains: dict[str, GainBoundsModel]) -> None:
    """Every gain known, its bounds ordered, inside the gain's own range and positive on a log scale."""
    if not gains:
        raise ConfigError(f"{sp}: gains: the space is empty; name at least one of {', '.join(TUNABLE)}")
    for name, b in gains.items():
        where = f"{sp}: gains.{name}"
        if name not in TUNABLE:
            raise ConfigError(f"{where}: unknown gain; the searchable gains are {', '.join(TUNABLE)}")
        rng = TUNABLE[name].bounds
        if b.low > b.high:
            raise ConfigError(f"{where}: low {b.low:g} is above high {b.high:g} (inverted bounds)")
        if b.low < rng.minimum:
            raise ConfigError(f"{where}.low: {b.low:g} is below the gain's bound {rng.minimum:g} {rng.unit}")
        if b.high > rng.maximum:
            raise ConfigError(f"{where}.high: {b.high:g} is above the gain's bound {rng.maximum:g} {rng.unit}")
        if b.scale == "log" and b.low <= 0:
            raise ConfigError(f"{where}.low: {b.low:g} must be > 0 on scale log")


def _check_start_points(sp: Path, points: list[dict[str, float]], gains: dict[str, GainBoundsModel]) -> None:
    """Each start point names every gain of the space, no other, each inside its bounds."""
    for i, point in enumerate(points):
        where = f"{sp}: start_points[{i}]"
        if set(point) != set(gains):
            missing, extra = sorted(set(gains) - set(point)), sorted(set(point) - set(gains))
            raise ConfigError(
                f"{where}: must name exactly the space's gains (missing {missing}, not in the space {extra})"
            )
        for name, value in point.items():
            b = gains[name]
            if not b.low <= value <= b.high:
                raise ConfigError(f"{where}.{name}: {value:g} is outside the space's [{b.low:g}, {b.high:g}]")


def _family(model: FamilyModel, index: int, space_path: Path, base_path: Path, base: dict[str, Any]) -> Family:
    where = f"{space_path}: families[{index}] ({model.name})"
    if model.config is None:
        data, source = base, str(base_path)
    else:
        path = (space_path.parent / model.config).resolve()
        data, source = _read_yaml(path, "family's config"), str(path)
    data = copy.deepcopy(data)
    for key, value in model.overrides.items():
        try:
            set_path(data, key, value)
        except KeyError:
            raise ConfigError(f"{where}: overrides.{key}: a part of the path is not a section of the config") from None
    # The config's own validation names a typo in a path (extra keys are refused) or a bad value.
    cfg = parse_config(data, f"{where}: {source} with its overrides")
    lag = model.command_lag_cycles
    if lag is None:
        lag = 1 if cfg.hal.kind == "canopen" else cfg.sim.command_lag_cycles
    return Family(model.name, source, data, model.trials, model.holdout_trials, model.weight, lag)


def load_space(space_path: Path | str, config_path: Path | str) -> TuneSpace:
    """Read and validate ``space_path`` against the config ``config_path`` (the families' default
    config); ConfigError naming the key, the value and the bound."""
    sp, cp = Path(space_path), Path(config_path)
    raw = _read_yaml(sp, "space file")
    try:
        model = SpaceModel.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_describe(exc, str(sp))) from None
    _check_gains(sp, model.gains)
    _check_start_points(sp, model.start_points, model.gains)
    base = _read_yaml(cp, "config")
    parse_config(base, str(cp))
    families = tuple(_family(f, i, sp, cp, base) for i, f in enumerate(model.families))
    o = model.objective
    try:
        weights = ObjectiveWeights(
            o.quantile, o.tracking_quantile, o.tracking_max, o.sync_quantile, o.sync_max, o.saturation_mm, o.at_bound_mm
        )
        aggregate = Aggregate(o.aggregate.mean, o.aggregate.worst, o.aggregate.excess)
    except ArcsyncError as exc:
        raise ConfigError(f"{sp}: {exc}") from None
    gains = tuple(GainAxis(n, b.low, b.high, b.scale == "log") for n, b in model.gains.items())
    return TuneSpace(
        str(sp),
        model.generation,
        model.sampler,
        gains,
        families,
        weights,
        aggregate,
        o.relative_to == "pid",
        model.holdout.trials,
        tuple(dict(p) for p in model.start_points),
    )
