#!/usr/bin/env bash
# Set up, then run the main job: the paper's experiment in simulation on the reference
# scenario, all three controllers on the same 10 trials, with the paper's figures in out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/arcsync simulate --config configs/reference.yaml --compare --trials 10 --plots out/figures "$@"
