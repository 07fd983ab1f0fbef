#!/usr/bin/env bash
# The main job: set up, then run voxslam (default method) on the built-in simulated
# sequence, clean and with the thesis's noise, and print the thesis-style summary table.
# The results folders go to results/ (results/latest is the newest run).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MPLBACKEND=Agg
exec .venv/bin/voxslam run --noise both --out results "$@"
