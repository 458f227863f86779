"""Save the configuration in force: gains, limits and estimator written to a new YAML file.

The file is the config the server started from with every controller's gains as they are now
(``PATCH /api/gains``, identification's apply and ``PUT /api/controller`` change them at
runtime; until now only the audit log had them), the active controller as ``loop.controller``,
and the safety limits and velocity estimator (fixed for the server's life, so those of the
start-up file).  It goes beside the start-up file, is validated by loading it back with the
project's own loader, and is never written over an existing file (``open(..., "x")``).

The config shares ``controllers.sync`` (kp, ks) and ``controllers.estimates`` (θ0 and its box)
between AC and ARC, which may differ at runtime: the active controller's are written (ARC's when
PID is active), and every value of the other one that the file could not hold is named in
``not_saved``, in the answer and in the file's header.
"""

from __future__ import annotations

import datetime
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml

from arcsync_core.errors import ConfigError
from arcsync_core.registry import REGISTRY
from server.config import load_config
from server.config.loading import parse_config
from server.machine.refusal import Reason
from server.service.errors import ServiceError

Gains = Mapping[str, Any]
"""One controller's gains as the machine gives them: name → per-axis list or axis × parameter lists."""

FILE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}\.yaml$")
"""A file name the caller may give: a plain name (no path, no separator, not hidden) ending ``.yaml``."""
PARAMETER_COLUMNS = ("theta1", "theta2", "d")
"""The columns of an axis × parameter gain: the suffixes of its config keys (``gamma_theta1``)."""
ESTIMATE_KEYS = {"theta1": "theta1_v_s2_mm", "theta2": "theta2_v_s_mm", "d": "d_v"}
"""``controllers.estimates``'s sections by parameter column."""
BOX_KEYS = {"theta0": "initial", "theta_min": "min", "theta_max": "max"}
"""The gains that make the estimates' box, and their key in each estimates section."""
SYNC_GAINS = ("kp_1_s", "ks_1_s")
"""Gains kept in the shared ``controllers.sync`` section."""


def check_file_name(name: str) -> str:
    """``name`` if it is a plain ``.yaml`` file name, else refused naming the rule."""
    if "/" in name or "\\" in name or not FILE_NAME.match(name) or ".." in name:
        raise ServiceError(
            Reason.INVALID,
            f"file_name: {name!r} must be a plain file name ending .yaml (letters, digits, '.', '_', '-'; "
            "no path separators, at most 105 characters, not starting with '.')",
        )
    return name


def default_name(source: Path, when: datetime.datetime) -> str:
    """``<stem>.saved-<UTC stamp>.yaml``, or ``...-2.yaml`` and on when saved twice in a second."""
    stem = f"{source.stem}.saved-{when.strftime('%Y%m%dT%H%M%SZ')}"
    name, n = f"{stem}.yaml", 2
    while source.with_name(name).exists():
        name, n = f"{stem}-{n}.yaml", n + 1
    return name


def _columns(matrix: list[list[float]]) -> dict[str, list[float]]:
    """An axis × parameter gain (3, 3) as one per-axis list per parameter column."""
    return {col: [float(matrix[axis][j]) for axis in range(3)] for j, col in enumerate(PARAMETER_COLUMNS)}


def _shared_source(gains: Mapping[str, Gains], active: str) -> str | None:
    """The adaptive controller whose sync and estimates go into the shared sections."""
    adaptive = [name for name in gains if "theta0" in gains[name]]
    if active in adaptive:
        return active
    return "arc" if "arc" in adaptive else (adaptive[0] if adaptive else None)


def config_in_force(data: dict[str, Any], gains: Mapping[str, Gains], active: str) -> tuple[dict[str, Any], list[str]]:
    """``data`` (the start-up config, as loaded YAML) with the gains in force of every controller and
    ``loop.controller`` = ``active``; and the values it could not hold (see the module docstring)."""
    out = yaml.safe_load(yaml.safe_dump(data))  # a deep copy of plain data
    controllers = out.setdefault("controllers", {})
    shared = _shared_source(gains, active)
    not_saved: list[str] = []
    for spec in REGISTRY:
        values = gains.get(spec.name)
        if values is None:
            continue
        section: dict[str, Any] = {}
        settings = {s.name for s in spec.settings}
        for name, value in values.items():
            if name in settings:
                section[name] = [float(v) for v in value]
            elif name in ("gamma", "epsilon"):
                for col, column in _columns(value).items():
                    if f"{name}_{col}" in settings:
                        section[f"{name}_{col}"] = column
        # A controller tuned like another with the same values keeps no section of its own.
        if section:
            controllers[spec.name] = {**(controllers.get(spec.name) or {}), **section}
        for name in (*SYNC_GAINS, *BOX_KEYS):
            if name not in values:
                continue
            if spec.name == shared:
                _write_shared(controllers, name, values[name])
            elif shared is not None and values[name] != gains[shared].get(name):
                not_saved.append(f"{spec.name}.{name}: {values[name]} (the file holds {shared}'s)")
    out.setdefault("loop", {})["controller"] = active
    return out, not_saved


def _write_shared(controllers: dict[str, Any], name: str, value: Any) -> None:
    if name in SYNC_GAINS:
        controllers.setdefault("sync", {})[name] = [float(v) for v in value]
        return
    estimates = controllers.setdefault("estimates", {})
    for col, column in _columns(value).items():
        estimates.setdefault(ESTIMATE_KEYS[col], {})[BOX_KEYS[name]] = column


def save_config(
    source: Path,
    gains: Mapping[str, Gains],
    active: str,
    file_name: str | None,
    applied_tick: int,
    now: Callable[[], datetime.datetime] = lambda: datetime.datetime.now(datetime.UTC),
) -> dict[str, Any]:
    """Write the configuration in force beside ``source`` as ``file_name`` (None: a name with the
    time), validated by loading it back; refused (409) if the file exists, (422) if the name is
    not a plain ``.yaml`` name or the result does not load (and then nothing is left on disk)."""
    when = now()
    name = check_file_name(file_name) if file_name is not None else default_name(source, when)
    path = source.with_name(name)
    data = yaml.safe_load(source.read_text(encoding="utf-8"))
    merged, not_saved = config_in_force(data, gains, active)
    header = [
        f"# The configuration in force on {when.isoformat(timespec='seconds')}, saved by arcsync from {source.name}",
        f"# (gains as of loop tick {applied_tick}; controller {active}). Comments of the source are dropped.",
        *(f"# not saved (the file shares one value): {line}" for line in not_saved),
    ]
    text = "\n".join(header) + "\n" + yaml.safe_dump(merged, sort_keys=False)
    # Checked before anything is written (a refusal leaves no file), and loaded back after.
    try:
        parse_config(merged, name)
    except ConfigError as exc:
        raise ServiceError(Reason.INVALID, f"config: the configuration in force does not validate: {exc}") from None
    try:
        with path.open("x", encoding="utf-8") as f:
            f.write(text)
    except FileExistsError:
        raise ServiceError(
            Reason.CONFLICT, f"file_name: {name!r} exists beside {source.name}; never written over"
        ) from None
    except OSError as exc:
        raise ServiceError(Reason.FAILED, f"file_name: cannot write {path}: {exc.strerror}") from None
    try:
        load_config(path)
    except ConfigError as exc:
        path.unlink(missing_ok=True)
        raise ServiceError(Reason.INVALID, f"config: the saved file does not load back: {exc}") from None
    return {
        "path": str(path),
        "file_name": name,
        "controller": active,
        "applied_tick": applied_tick,
        "not_saved": not_saved,
    }
