#!/usr/bin/env bash
# Create .venv with Python 3.11 and install arcsync with its dev tools. Idempotent: when
# pyproject.toml has not changed since the last install, nothing is reinstalled.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3.11}"
command -v "$PYTHON" >/dev/null || PYTHON=python3
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.arcsync-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  # The editable build prints a setuptools notice about same-named folders; it is expected here,
  # so it is filtered out of the log shown. Any failure still stops the script with pip's log.
  log=$(mktemp)
  if ! .venv/bin/python -m pip install --quiet --disable-pip-version-check -e '.[dev]' >"$log" 2>&1; then
    cat "$log"; rm -f "$log"; exit 1
  fi
  grep -v -e 'BuildBackendWarning' -e '^ *!!' -e '^ *\*\*\*' -e 'Please be careful' -e 'name as your package' \
    -e 'WheelFile(wheel_path' -e '^ *$' -e 'is neither a file nor a directory' "$log" || true
  rm -f "$log"
  echo "$want" > "$stamp"
fi
# The compiled kernel (numba): compiled once per version and machine (tens of seconds on a fresh
# one), loaded from its cache in well under a second after that.  Done here, with its time
# printed, so that no server or test start pays for it unannounced.
.venv/bin/python -m arcsync_core.warmup
