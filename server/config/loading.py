"""Reading and validating a config, and describing what is wrong with it: the YAML path, the
value and the bound, one line per fault."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from arcsync_core.errors import ConfigError
from server.config.model import ArcsyncConfig


def _format_loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + part
    return out


def _describe(error: ValidationError, source: str) -> str:
    lines = []
    for item in error.errors():
        loc = tuple(p for p in item["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        where = _format_loc(loc) or "(top level)"
        value = item.get("input")
        shown = "" if item["type"] == "missing" else f" {value!r}:"
        msg = item["msg"].removeprefix("Value error, ")
        lines.append(f"{source}: {where}:{shown} {msg}")
    return "\n".join(lines)


def parse_config(data: Any, source: str = "<config>") -> ArcsyncConfig:
    """Validate an already-loaded mapping; raise ConfigError naming path, value and bound."""
    try:
        return ArcsyncConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_describe(exc, source)) from None


def load_config(path: Path | str) -> ArcsyncConfig:
    """Read and validate a YAML config file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the config: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: the top level must be a mapping of keys, got {type(data).__name__}")
    return parse_config(data, str(p))
