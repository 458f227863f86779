#!/usr/bin/env bash
# Set up, then run the console: the control service on the sim HAL with the reference config.
# Open http://127.0.0.1:8000/ (the console; give the token from data/token) or /docs (the API).
# Extra flags go to `arcsync serve`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
echo "arcsync: console at http://127.0.0.1:8000/ (write token in data/token), API docs at http://127.0.0.1:8000/docs"
exec .venv/bin/arcsync serve --config configs/reference.yaml "$@"
