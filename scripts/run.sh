#!/usr/bin/env bash
# Set up, then run the console: the control service on the sim HAL with the reference config,
# on http://127.0.0.1:8000 (API docs at /docs). Extra flags go to `arcsync serve`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/arcsync serve --config configs/reference.yaml "$@"
