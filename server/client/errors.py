"""The server's refusals as exceptions, with the field, value and bound it named.

Every 4xx/5xx body of the API is ``{"detail": "...", ...}``, and a detail is one or more
problems separated by ``"; "``, each worded ``field: value: why`` (a body that failed validation,
:func:`server.service.requests.describe_errors`) or ``field: value unit why the bound`` (a refusal
of the machine or the service, e.g. ``targets_mm[0]: 120.0 mm is outside the soft limits
[-105.0, 105.0] mm``).  :func:`parse_detail` reads both into :class:`Problem`\\ s; the exception
keeps the whole detail too, since a wording it does not know still tells a human what happened.

Imports nothing from the server: a script that only drives the machine needs this package and
httpx alone.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

# A field, with the axis the machine adds in words (``gains.arc.kp_1_s[0] (axis 0): ...``).
_FIELD = re.compile(r"^\s*([A-Za-z_][\w.\[\]/{}-]*)(?:\s*\([^)]*\))?:\s*(.*)$", re.S)
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?inf|nan"
_LEADING_VALUE = re.compile(rf"^({_NUMBER}|'[^']*'|\"[^\"]*\"|\[[^\]]*\]|True|False|None)(?::\s*|\s+)(.*)$", re.S)
# How the server words a bound: an interval, or a comparison followed by a number (with unit).
_INTERVAL = re.compile(r"(\[[^\]]*\]\s*[^\s;,()]*)")
_COMPARED = re.compile(
    rf"(?:less than or equal to|greater than or equal to|less than|greater than|at most|at least|"
    rf"above|below|its limit|its bound|the floor|limit|bound|<=|>=|<|>|=)\s+({_NUMBER})(\s*[^\s;,()]*)"
)


@dataclass(frozen=True)
class Problem:
    """One thing the server refused: ``field`` (``targets_mm[0]``, ``gains.kp.1``; ``body`` for
    the whole request), ``value`` as the server printed it (None when it named none), ``bound``
    as the server printed it (``[-105.0, 105.0] mm``, ``50``; None when it named none) and
    ``message``, the server's words after the field (the value and unit included)."""

    field: str
    value: str | None
    bound: str | None
    message: str


def parse_detail(detail: str) -> list[Problem]:
    """The problems in a refusal's ``detail`` (see the module's docstring).  A part that names no
    field continues the problem before it (``...; the shortest duration_s that passes is 0.53 s``),
    or is a problem of field ``body`` when it comes first."""
    problems: list[Problem] = []
    for part in _split(detail):
        m = _FIELD.match(part)
        if m is None:
            if problems:
                last = problems[-1]
                message = f"{last.message}; {part.strip()}"
                problems[-1] = Problem(last.field, last.value, last.bound or _bound(part), message)
            else:
                problems.append(Problem("body", None, _bound(part), part.strip()))
            continue
        name, rest = m.group(1), m.group(2).strip()
        v = _LEADING_VALUE.match(rest)
        value = None if v is None else v.group(1)
        problems.append(Problem(name, value, _bound(rest if v is None else v.group(2)), rest))
    return problems


def _split(detail: str) -> list[str]:
    """``detail`` cut at ``"; "`` outside brackets (a list value may hold ``;`` in its repr)."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(detail):
        if ch in "[(":
            depth += 1
        elif ch in "])":
            depth = max(0, depth - 1)
        elif ch == ";" and depth == 0 and detail[i + 1 : i + 2] == " ":
            parts.append(detail[start:i])
            start = i + 2
    parts.append(detail[start:])
    return [p for p in parts if p.strip()]


def _bound(text: str) -> str | None:
    """The bound a message names: its last comparison with a number (``... above 0.9 × 10 V =
    9 V`` names 9 V, the budget; ``above its bound 1000 1/s (range [0.1, 1000] 1/s)`` 1000 1/s),
    else its first interval (``outside the soft limits [-5.0, 105.0] mm``)."""
    compared = list(_COMPARED.finditer(text))
    if compared:
        c = compared[-1]
        return (c.group(1) + c.group(2)).strip()
    m = _INTERVAL.search(text)
    return None if m is None else m.group(1).strip()


class ArcsyncClientError(Exception):
    """Anything this client raises on purpose."""


@dataclass
class Refused(ArcsyncClientError):
    """The server answered a request with an error status.

    ``status``: the HTTP status (401 no token, 404 no such thing, 409 the machine's state does not
    allow it, 422 a value out of its bounds, 503 the loop is not answering, 507 the disk is nearly
    full); ``detail``: the server's message; ``problems``: it, read field by field; ``body``: the
    whole JSON answer (an identification that ended without a fit carries its record there)."""

    method: str
    path: str
    status: int
    detail: str
    body: Any = None
    problems: list[Problem] = field(default_factory=list)

    def __post_init__(self) -> None:
        super().__init__(self.detail)
        if not self.problems:
            self.problems = parse_detail(self.detail)

    def __str__(self) -> str:
        return f"{self.method} {self.path}: {self.status}: {self.detail}"

    @property
    def field(self) -> str | None:
        """The first problem's field (most refusals name one)."""
        return self.problems[0].field if self.problems else None

    @property
    def value(self) -> str | None:
        """The first problem's value, as the server printed it."""
        return self.problems[0].value if self.problems else None

    @property
    def bound(self) -> str | None:
        """The first problem's bound, as the server printed it."""
        return self.problems[0].bound if self.problems else None


class Unauthorized(Refused):
    """401: a write without the right token."""


class NotFound(Refused):
    """404: no such move, run, program, capture or identification."""


class Conflict(Refused):
    """409: the machine's state does not allow it now (disabled, faulted, moving, one already running)."""


class Invalid(Refused):
    """422: a value outside its bounds, a move the plant cannot follow, a malformed body."""


class Unavailable(Refused):
    """503: the loop is not answering (stalled, or gone)."""


class InsufficientStorage(Refused):
    """507: the data directory's disk is nearly full; motion is refused until space is freed."""


REFUSALS: dict[int, type[Refused]] = {
    401: Unauthorized,
    404: NotFound,
    409: Conflict,
    422: Invalid,
    503: Unavailable,
    507: InsufficientStorage,
}
"""The exception each status is raised as; any other error status raises :class:`Refused`."""


class Ended(ArcsyncClientError):
    """What a wait helper waited for ended without success: a move aborted or failed (a stop, a
    trip, an e-stop, a cancel, a replan that no longer fits), a program aborted, an identification
    with no fit.  ``record``: the last record the server gave; ``reason``: why, in its words."""

    def __init__(self, what: str, state: str, reason: str, record: dict[str, Any]) -> None:
        super().__init__(f"{what} {state}: {reason}")
        self.what = what
        self.state = state
        self.reason = reason
        self.record = record


class WaitTimeout(ArcsyncClientError, TimeoutError):
    """A wait helper gave up after its timeout; ``record``: the last record the server gave."""

    def __init__(self, what: str, timeout_s: float, record: dict[str, Any] | None) -> None:
        state = None if record is None else record.get("state")
        super().__init__(f"{what}: still {state} after {timeout_s:g} s")
        self.what = what
        self.timeout_s = timeout_s
        self.record = record
