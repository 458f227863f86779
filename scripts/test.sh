#!/usr/bin/env bash
# Set up (the venv, and chromium for the browser tests), then run every check: ruff (lint and format), mypy,
# and the whole pytest suite.  Arguments go to pytest: the fast lane is `bash scripts/test.sh -m "not e2e"`.
# pytest's exit 5 (no tests collected) is a failure like any other non-zero exit.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/ensure-chromium.sh
echo "== ruff"
.venv/bin/ruff check .
.venv/bin/ruff format --check .
echo "== mypy"
.venv/bin/mypy
echo "== pytest"
.venv/bin/python -m pytest "$@"
