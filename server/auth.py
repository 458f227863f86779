"""Write access: ``Authorization: Bearer <token>`` on every endpoint that changes anything.

The token comes from ``ARCSYNC_TOKEN`` or, failing that, from ``<data_dir>/token``, generated
at first start with mode 0600 (readable by its owner only) and printed once.  Reads are open.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import secrets
import sys
from pathlib import Path

from arcsync_core.errors import ConfigError

ENV_TOKEN = "ARCSYNC_TOKEN"


MIN_TOKEN_CHARS = 16


def env_token() -> str | None:
    """``ARCSYNC_TOKEN`` if set, checked: :class:`ConfigError` if it is too short to be a secret.
    ``serve`` asks at its very start, so a weak token is refused in a line, before anything runs."""
    env = os.environ.get(ENV_TOKEN)
    if env and len(env) < MIN_TOKEN_CHARS:
        raise ConfigError(f"{ENV_TOKEN}: a token of {len(env)} characters is too short (at least {MIN_TOKEN_CHARS})")
    return env or None


def load_or_create_token(data_dir: Path) -> str:
    """The write token: the environment's, else the stored one, else a new one (printed once)."""
    env = env_token()
    if env:
        return env
    path = data_dir / "token"
    if path.exists():
        return path.read_text(encoding="utf-8").strip()
    data_dir.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(token + "\n")
    print(f"arcsync: generated the write token (stored in {path}, mode 0600): {token}", file=sys.stderr)
    return token


def token_matches(expected: str, header: str | None) -> bool:
    """Whether an Authorization header carries the expected bearer token (constant-time)."""
    if not header or not header.startswith("Bearer "):
        return False
    return hmac.compare_digest(header[len("Bearer ") :].strip().encode(), expected.encode())


def is_loopback(host: str) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(host: str) -> None:
    """Refuse a non-loopback bind address unless the token is set in the environment."""
    if not is_loopback(host) and not os.environ.get(ENV_TOKEN):
        raise ConfigError(
            f"server.host: {host!r} is not a loopback address; set {ENV_TOKEN} to serve beyond this machine"
        )


def estop_admitted(expected: str, authorization: str | None) -> bool:
    """Whether an e-stop request with this Authorization header may act: the one place that
    decides, for the e-stop listener and for ``POST /api/estop`` on the API alike.

    Anyone who can reach it may stop the machine, as anyone at the cabinet may press the
    mushroom button: stopping is never the dangerous direction (arming and motion need the token).
    The callers still tell a token holder apart for the audit log.
    """
    del expected, authorization  # admitted whoever asks; kept so that a site can tighten it here
    return True
