"""The console's number fields: text as typed, read here, bounds left to the service.

viser 1.1.1's number input rewrites what was typed when it loses focus: it clamps to its min and
max (120 in a field with max 105 became 105, and Go moved there) and drops what it cannot parse
character by character ("1e3" became 13, "4e-5" became -45, "1e12" became 112).  So the console's
numbers are text inputs, and this module reads them: a value is either exactly the number typed
or a refusal that names the field and says why; it never becomes another number.  Bounds (soft
limits, gain ranges) are not checked here at all: the value goes to the same service call as
REST's, whose refusal the console shows word for word.
"""

from __future__ import annotations

import math

from server.machine.refusal import Reason
from server.service.errors import ServiceError


def parse_number(label: str, text: str) -> float:
    """The number in ``text`` (decimal or scientific notation: ``1e3``, ``4e-5``), as typed.

    Raises :class:`ServiceError` (``invalid``) naming ``label`` for a blank field, text that is not a
    number, or one that is not finite (``inf``, ``nan``): a blank is never "the last value".
    """
    stripped = text.strip()
    if not stripped:
        raise ServiceError(Reason.INVALID, f"{label}: blank; type a number")
    try:
        value = float(stripped)
    except ValueError:
        raise ServiceError(Reason.INVALID, f"{label}: {stripped!r} is not a number") from None
    if not math.isfinite(value):
        raise ServiceError(Reason.INVALID, f"{label}: {stripped!r} is not a finite number")
    return value


def format_number(value: float) -> str:
    """``value`` as the shortest text that reads back as exactly ``value`` (``40``, ``0.125``, ``1e-05``).

    Shortest round trip, so that a field showing a value in force and applied unchanged applies
    that value, not a rounded one; a whole number without its ``.0``.
    """
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text
