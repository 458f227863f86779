"""Writing a point into a config: a new file beside the old one (never over it), or the same edit
on a config's own text for shipping tuned gains.

The edit is on the text, line by line, so that every comment of the config survives: each gain's
key is found by its YAML path (indentation), its value replaced and its comment kept.  The result
is loaded back and must carry exactly the point; if not, nothing is left behind.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from arcsync_core.errors import ConfigError
from server.config import parse_config
from server.tuning.gains import TUNABLE, get_path

_KEY = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z0-9_]+):(?P<rest>.*)$")
_VALUE = re.compile(r"^(?P<space>\s*)(?P<value>[^#\s][^#]*?)(?P<comment>\s+#.*)?$")
MAX_SUFFIX = 1000


def _number(x: float) -> str:
    return repr(float(x))


def edit_text(text: str, point: dict[str, float]) -> str:
    """``text`` (a config's YAML) with each gain of ``point`` set on every axis; ConfigError when a
    gain's key is not in the text.  A value on the key's line (``k: [0.3, 0.3, 0.3]  # unit``) keeps
    its comment; a block list under the key (``- 0.3`` lines, as ``yaml.safe_dump`` writes) becomes
    one line."""
    wanted = {TUNABLE[name].path: name for name in point}
    done: set[str] = set()
    stack: list[tuple[int, str]] = []
    out = []
    skip_items_at: int | None = None  # the indentation of a replaced block list's key
    for line in text.splitlines(keepends=True):
        if skip_items_at is not None:
            stripped = line.lstrip(" ")
            if stripped.startswith("- ") and len(line) - len(stripped) >= skip_items_at:
                continue
            skip_items_at = None
        m = _KEY.match(line.rstrip("\n"))
        if m is None or line.lstrip().startswith("#"):
            out.append(line)
            continue
        indent = len(m["indent"])
        while stack and stack[-1][0] >= indent:
            stack.pop()
        path = ".".join([k for _, k in stack] + [m["key"]])
        value = _VALUE.match(m["rest"])
        if value is None and path in wanted:  # a block list follows: one line replaces it
            name = wanted[path]
            v = _number(point[name])
            new = f"[{v}, {v}, {v}]" if TUNABLE[name].per_axis else v
            out.append(f"{m['indent']}{m['key']}: {new}\n")
            done.add(path)
            skip_items_at = indent
            continue
        if value is None:  # a section: its keys follow, indented
            stack.append((indent, m["key"]))
            out.append(line)
            continue
        if path in wanted:
            name = wanted[path]
            v = _number(point[name])
            new = f"[{v}, {v}, {v}]" if TUNABLE[name].per_axis else v
            end = "\n" if line.endswith("\n") else ""
            line = f"{m['indent']}{m['key']}:{value['space']}{new}{value['comment'] or ''}{end}"
            done.add(path)
        out.append(line)
    missing = sorted(set(wanted) - done)
    if missing:
        raise ConfigError(f"the config has no one-line key {', '.join(missing)} to write the tuned gains into")
    return "".join(out)


def check_written(text: str, point: dict[str, float], source: str) -> None:
    """The edited text validates as a config and carries exactly ``point``; ConfigError if not."""
    data = yaml.safe_load(text)
    parse_config(data, source)
    for name, value in point.items():
        gain = TUNABLE[name]
        got = get_path(data, gain.path)
        expect = [float(value)] * 3 if gain.per_axis else float(value)
        if got != expect:
            raise ConfigError(f"{source}: {gain.path}: wrote {got!r}, expected {expect!r}")


def holdout_failure(summary: dict[str, Any]) -> str | None:
    """Why a campaign's best point must not be written (None: it may): no held-out check, or a
    family on which the tuned gains did worse than PID on the held-out seeds."""
    holdout = summary.get("holdout")
    if not holdout or not holdout.get("families"):
        return "the campaign ran no held-out check"
    worse = [row["family"] for row in holdout["families"] if not row.get("tuned_no_worse_than_pid")]
    if worse:
        return f"on held-out seeds the tuned gains did worse than PID on {', '.join(worse)}"
    return None


def write_beside(config_path: Path, point: dict[str, float], campaign_id: int, header: str) -> Path:
    """A new config ``<stem>-tuned-<campaign>[-n].yaml`` beside ``config_path`` with ``point``'s
    gains and ``header`` (comment lines) on top; never over an existing file."""
    text = config_path.read_text(encoding="utf-8")
    edited = "".join(f"# {line}\n" for line in header.splitlines()) + edit_text(text, point)
    check_written(edited, point, str(config_path))
    for n in range(1, MAX_SUFFIX + 1):
        suffix = f"-tuned-{campaign_id}" + ("" if n == 1 else f"-{n}")
        target = config_path.with_name(f"{config_path.stem}{suffix}{config_path.suffix}")
        try:
            with target.open("x", encoding="utf-8") as f:  # "x": refuse to replace a file that is there
                f.write(edited)
        except FileExistsError:
            continue
        return target
    raise ConfigError(f"{config_path}: {MAX_SUFFIX} tuned copies exist already beside it; none written")
